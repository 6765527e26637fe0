"""What a series runs: its plan, validated before anything starts, and the points it expands to.

A grid series runs the product of its grids (the first key outermost), each point `repeat`
times in a row. A tune series runs one bounded 1-D search of its tune key per point of its grid
(for instance per frequency), the search's next value chosen from the runs made so far
(ppam_core/tuner.py), so a resumed series continues exactly where it stopped.

Every key is a numeric configuration key, validated with the configuration's own ranges: an
error names the key, the value and the allowed range.
"""

from __future__ import annotations

import itertools
import math
import re
from typing import Any, Literal, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ppam_core.config import ConfigError, ExperimentConfig, _schema_field, build_config, deep_merge, nest

Objective = Literal["exergy_in_j", "air_in_mg", "valve_action_ms"]
OBJECTIVES: tuple[str, ...] = get_args(Objective)
OBJECTIVE_UNITS = {"exergy_in_j": "J", "air_in_mg": "mg", "valve_action_ms": "ms"}
MAX_RUNS = 2000  # a series of more runs is refused: a typo in a STEP, not an experiment
PS_KEY = "controller.ps_nm"


class SeriesPlan(BaseModel):
    """The whole series as stored in runs.sqlite: `config` holds the fixed settings (the same
    partial configuration as POST /api/runs), `grid` the values of each varied key."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["grid", "tune"]
    grid: dict[str, list[float]] = Field(default_factory=dict, description="KEY -> its values; a tune runs per point")
    repeat: int = Field(1, ge=1, le=50, description="runs per grid point (a grid series)")
    tune: dict[str, tuple[float, float]] = Field(default_factory=dict, description="the one KEY -> [lo, hi] searched")
    objective: Objective = Field("exergy_in_j", description="per period, over the run's energy window")
    tracking_max_deg: float | None = Field(None, gt=0.0, le=90.0,
                                           description="a tune's constraint: RMS tracking error at most this")
    max_runs: int = Field(12, ge=4, le=200, description="runs per tune at most")
    resolution: float = Field(0.5, gt=0.0, le=100.0, description="a tune's smallest step of its key")
    rest_s: float = Field(60.0, ge=0.0, le=600.0, description="rest before each run: at most this long (s)")
    settle_deg: float = Field(2.0, gt=0.0, le=180.0,
                              description="still: the angle's swing over the last 0.5 s of rest at most this (deg)")
    config: dict[str, Any] = Field(default_factory=dict, description="the fixed settings (partial configuration)")

    @model_validator(mode="after")
    def _shape(self) -> SeriesPlan:
        if self.kind == "grid" and not self.grid:
            raise ValueError("a grid series needs at least one grid key")
        if self.kind == "grid" and self.tune:
            raise ValueError("a grid series takes no tune key (kind 'tune' searches one)")
        if self.kind == "tune" and len(self.tune) != 1:
            raise ValueError(f"a tune series searches exactly one key, got {len(self.tune)}")
        for key, values in self.grid.items():
            if not values:
                raise ValueError(f"grid {key}: no values")
        for key, (lo, hi) in self.tune.items():
            if not lo < hi:
                raise ValueError(f"tune {key}: [{lo:g}, {hi:g}] must have lo < hi")
            if key in self.grid:
                raise ValueError(f"{key} is both tuned and on the grid")
        return self

    @property
    def tune_key(self) -> str | None:
        return next(iter(self.tune), None)

    def points(self) -> list[dict[str, float]]:
        """The grid's points in order (one empty point for a tune without a grid)."""
        keys = list(self.grid)
        return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(self.grid[k] for k in keys))]

    def grid_runs(self) -> list[dict[str, float]]:
        """A grid series' runs in order: each point `repeat` times."""
        return [p for p in self.points() for _ in range(self.repeat)]

    def n_planned(self) -> int:
        """Runs the plan makes at most (a tune may stop earlier)."""
        return len(self.grid_runs()) if self.kind == "grid" else len(self.points()) * self.max_runs

    def run_config(self, base: dict[str, Any], values: dict[str, float]) -> ExperimentConfig:
        """One run's configuration: the service's, the fixed settings, then the point's values. A
        series over p_s runs it constant (ps_mode = constant), else the values would not apply."""
        data = deep_merge(base, self.config)
        for key, value in values.items():
            data = deep_merge(data, nest(key, value))
        if PS_KEY in values:
            data = deep_merge(data, {"controller": {"ps_mode": "constant"}})
        return build_config(data)


def numeric_key_problem(key: str) -> str | None:
    """Why `key` cannot be varied by a series (None when it can)."""
    info = _schema_field(key)
    if info is None:
        return f"unknown key '{key}': a series varies a numeric configuration key such as {PS_KEY}"
    ann = info.annotation
    if get_origin(ann) is not None or ann not in (float, int):
        return f"{key} is not a numeric configuration key"
    return None


def validate_plan(plan: SeriesPlan, base: dict[str, Any]) -> None:
    """Every key numeric and every value within its range, checked by building each corner of
    the plan's configurations; ConfigError names each problem. Nothing is started before this."""
    problems = [p for key in [*plan.grid, *plan.tune] if (p := numeric_key_problem(key))]
    planned = plan.n_planned()
    if planned > MAX_RUNS:
        problems.append(f"the series would make {planned} runs, more than {MAX_RUNS}: narrow a grid or raise its STEP")
    if problems:
        raise ConfigError(problems)
    try:
        build_config(deep_merge(base, plan.config))
    except ConfigError as exc:
        raise ConfigError([f"config: {p}" for p in exc.problems]) from None
    for key, values in [*plan.grid.items(), *((k, list(v)) for k, v in plan.tune.items())]:
        for value in values:
            if not math.isfinite(value):
                problems.append(f"{key} = {value}: must be a finite number")
                continue
            try:
                plan.run_config(base, {key: value})
            except ConfigError as exc:
                problems.extend(exc.problems)
    if problems:
        raise ConfigError(list(dict.fromkeys(problems)))


def plan_from_body(body: dict[str, Any], base: dict[str, Any]) -> SeriesPlan:
    """A plan from a request or a stored document, validated; ConfigError names what is wrong."""
    try:
        plan = SeriesPlan.model_validate(body)
    except ValidationError as exc:
        raise ConfigError([f"{'.'.join(map(str, e['loc'])) or 'series'}: {e['msg'].removeprefix('Value error, ')}"
                           for e in exc.errors()]) from None
    validate_plan(plan, base)
    return plan


_RANGE = re.compile(r"^\s*([-+0-9.eE]+)\s*:\s*([-+0-9.eE]+)\s*(?::\s*([-+0-9.eE]+)\s*)?$")


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError([f"{what}: '{text}' is not a number"]) from None
    if not math.isfinite(value):
        raise ConfigError([f"{what}: '{text}' must be a finite number"])
    return value


def parse_grid(assignment: str) -> tuple[str, list[float]]:
    """`KEY=LO:HI:STEP` (HI included) or `KEY=v1,v2,...`."""
    key, sep, raw = assignment.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError([f"--grid '{assignment}': expected KEY=LO:HI:STEP or KEY=v1,v2,..."])
    m = _RANGE.match(raw)
    if m and m.group(3) is not None:
        lo, hi, step = (_number(g, f"--grid {key}") for g in m.groups())
        if step <= 0 or hi < lo:
            raise ConfigError([f"--grid {key}={raw}: needs LO <= HI and STEP > 0"])
        count = int(math.floor((hi - lo) / step + 1e-9)) + 1
        if count > MAX_RUNS:
            raise ConfigError([f"--grid {key}={raw}: {count} values, more than {MAX_RUNS}"])
        return key, [float(round(lo + i * step, 9)) for i in range(count)]
    if m:
        raise ConfigError([f"--grid {key}={raw}: a range needs a STEP (LO:HI:STEP)"])
    return key, [_number(v.strip(), f"--grid {key}") for v in raw.split(",") if v.strip()]


def parse_tune(assignment: str) -> tuple[str, tuple[float, float]]:
    """`KEY=LO:HI`."""
    key, sep, raw = assignment.partition("=")
    key = key.strip()
    m = _RANGE.match(raw) if sep else None
    if not key or m is None or m.group(3) is not None:
        raise ConfigError([f"--tune '{assignment}': expected KEY=LO:HI"])
    return key, (_number(m.group(1), f"--tune {key}"), _number(m.group(2), f"--tune {key}"))
