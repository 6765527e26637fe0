"""`make bench`: every timing figure of the project, each printed beside its target.

The host sets these numbers (other tenants on a shared VM, steal time, the scheduler), so a
figure that misses its target is reported `MISS` and never fails the run: `make test` checks
only what must hold on any host, and docs/performance.md records a measurement with the
machine's state. Benchmarks call `figure(name, value, unit, at_most=... | at_least=...)`; the
table is printed at the end of the session (and each figure as it is taken, with `-s`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest


@dataclass(frozen=True)
class Figure:
    name: str
    value: float
    unit: str
    at_most: float | None = None
    at_least: float | None = None

    def target(self) -> str:
        if self.at_most is not None:
            return f"<= {self.at_most:g} {self.unit}"
        if self.at_least is not None:
            return f">= {self.at_least:g} {self.unit}"
        return "-"

    def verdict(self) -> str:
        if self.at_most is None and self.at_least is None:
            return ""
        if not math.isfinite(self.value):
            return "MISS"
        ok = (self.at_most is None or self.value <= self.at_most) and (self.at_least is None or self.value >= self.at_least)
        return "ok" if ok else "MISS"

    def line(self) -> str:
        return f"{self.name:<62} {self.value:>12.4g} {self.unit:<7} target {self.target():<16} {self.verdict()}"


FIGURES: list[Figure] = []


@pytest.fixture()
def figure():
    def record(name: str, value: float, unit: str, *, at_most: float | None = None,
               at_least: float | None = None) -> Figure:
        f = Figure(name, float(value), unit, at_most, at_least)
        FIGURES.append(f)
        print(f"FIGURE {f.line()}")
        return f

    return record


def pytest_terminal_summary(terminalreporter) -> None:
    if not FIGURES:
        return
    terminalreporter.section("PPAM Lab benchmark figures (a MISS is reported, never failed)")
    for f in FIGURES:
        terminalreporter.write_line(f.line())
