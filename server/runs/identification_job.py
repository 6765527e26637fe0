"""One identification of recorded runs, the same for `ppam identify --run` and `POST /api/identify`
(and the dashboard's Model tab): the requested keys and bounds checked against the menu, the runs
read as records, the fit (ppam_core.identification.fit) on the executor the caller hands in.

Problems are ConfigErrors in the CLI's words (`--params KEY: ...`, `--bounds KEY=LO:HI: ...`,
`run N: ...`); the web names the body's fields instead (`web_problems`)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ppam_core.config import ConfigError, ExperimentConfig
from ppam_core.identification.fit import Identification, ProgressFn, identify
from ppam_core.identification.menu import MenuEntry, entry_for, parse_keys
from ppam_core.identification.record import CHANNELS, Record
from server.runs.identification_records import run_records

NEEDS = CHANNELS + ("valves",)  # every parameter is fitted to the angle and both pressures
MAX_RUNS = 20  # from the web: one request's records (its Jacobian grows with their windows)


@dataclass(frozen=True)
class IdentificationRequest:
    entries: tuple[MenuEntry, ...]
    bounds: dict[str, tuple[float, float]]  # only the keys given; the others keep the menu's

    @classmethod
    def parse(cls, params: str | Sequence[str],
              bounds: Iterable[tuple[str, Sequence[float]]] = ()) -> IdentificationRequest:
        """`params` as the CLI's KEY,KEY,... text or a list of keys; `bounds` (key, (lo, hi)) pairs.
        Whether the bounds contain the nominal value is checked by the fit (it knows the nominal)."""
        entries = parse_keys(params if isinstance(params, str) else ",".join(params))
        chosen = {e.key for e in entries}
        out: dict[str, tuple[float, float]] = {}
        for key, rng in bounds:
            entry_for(key)
            if key not in chosen:
                raise ConfigError([f"--bounds {key}: not among --params"])
            if len(rng) != 2:
                raise ConfigError([f"--bounds {key}: give [lo, hi]"])
            out[key] = (float(rng[0]), float(rng[1]))
        return cls(tuple(entries), out)


@dataclass(frozen=True)
class RunsIdentification:
    base: ExperimentConfig  # the nominal model the fit started from
    records: list[Record]
    result: Identification


def identify_records(records: Sequence[Record], request: IdentificationRequest, base: ExperimentConfig,
                     executor: Any, progress: ProgressFn | None = None) -> Identification:
    return identify(records, list(request.entries), base, request.bounds, executor, progress)


def identify_runs(data_dir: Path, run_ids: Sequence[int], request: IdentificationRequest, executor: Any,
                  progress: ProgressFn | None = None, sets: Sequence[str] = (),
                  base: ExperimentConfig | None = None) -> RunsIdentification:
    """The stored runs identified; the nominal model is `base` (the CLI's --config, the web's
    current configuration), else the first run's own."""
    records = run_records(data_dir, run_ids, sets, NEEDS)
    nominal = base if base is not None else records[0].config
    return RunsIdentification(nominal, records, identify_records(records, request, nominal, executor, progress))


_FIELDS = (("--params", "params"), ("--bounds", "bounds"), ("--run ", "runs: run "), ("run ", "runs: run "))


def web_problems(problems: Sequence[str]) -> list[str]:
    """The CLI's flags as the HTTP body's fields (`--params KEY` -> `params KEY`, `run 3: ...` -> `runs: run 3: ...`)."""
    out = []
    for p in problems:
        for flag, field in _FIELDS:
            if p.startswith(flag):
                p = field + p[len(flag):]
                break
        out.append(p)
    return out
