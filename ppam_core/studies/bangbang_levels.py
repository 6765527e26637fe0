"""Fine-tuning the bang-bang levels a..f (future work of the thesis: L1185, L1479, L1572).

The thesis tuned only the servo gains on the rig; its levels are Table 4.1's (simulation) and
Table 4.4's (rig, switching at 2.5 bar abs). Here, under the rig's conditions of the
rig-experiments study (Table 4.4, encoder velocity filtered at 10 Hz, initial trajectory; the
gains are the base configuration's), one pressure-independent set of six levels is searched per
frequency for the least inlet exergy per period, subject to a tracking bound: the RMS error may
not exceed what Table 4.4's levels give at that frequency and p_s (the calculated one).

Search: coordinate descent. Starting from the Table 4.4 set that applies at the frequency's
mean pressure (p_s / t_i(0) + P_atm), each level in turn (the dead zone c, d first, then b, e,
a, f) is tried at its magnitude times each factor, rounded to 5 mbar and kept in the order
a <= b <= c < d <= e <= f; the candidate of least exergy that keeps the tracking bound and
lowers the current set's exergy becomes the current set. The result is the least-exergy set
within the bound among all tried (Table 4.4 itself included: a saving of 0 means none beat
it). All candidates of one level, at every frequency, run as one batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from ppam_core.bangbang import TABLE_4_4_SWITCH_BAR_ABS, levels_from_config
from ppam_core.config import BangBangConfig, ExperimentConfig, with_updates
from ppam_core.joint import muscle_geometry
from ppam_core.params import calculated_ps_for, joint_params
from ppam_core.studies.executor import ProgressFn, map_tasks
from ppam_core.studies.grids import TABLE_4_5_FREQUENCIES_HZ
from ppam_core.studies.rig_experiments import experiment_config, rig_conditions
from ppam_core.studies.runs import SIMULATIONS, SimPoint, SimTask

LEVEL_NAMES = ("a", "b", "c", "d", "e", "f")
SEARCH_ORDER = (2, 3, 1, 4, 0, 5)  # c, d (the dead zone), b, e, a, f
FACTORS = (0.5, 0.75, 1.5, 2.0)
ROUNDS = 2
STEP_MBAR = 5.0
MIN_MAGNITUDE_MBAR = 5.0  # c and d: a dead zone narrower than the sensors' few mbar only chatters
MAX_MAGNITUDE_MBAR = 400.0

Levels = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class LevelsTrial:
    levels_mbar: Levels | None  # None: Table 4.4's pressure-dependent levels
    exergy_in_j: float  # per period, both muscles
    rms_error_deg: float
    valve_ms: float  # inlet + exhaust valve action per period


@dataclass(frozen=True)
class FrequencyLevels:
    frequency_hz: float
    ps_nm: float
    start_set: str  # which half of Table 4.4 the search started from
    table_4_4: LevelsTrial
    start: LevelsTrial
    best: LevelsTrial
    trials: list[LevelsTrial]

    @property
    def saving(self) -> float:
        """Fraction of Table 4.4's inlet exergy per period the best levels save."""
        return 1.0 - self.best.exergy_in_j / self.table_4_4.exergy_in_j


@dataclass(frozen=True)
class BangBangLevelsResult:
    kp: float
    kd: float
    rounds: int
    factors: tuple[float, ...]
    frequencies: list[FrequencyLevels] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"kp": self.kp, "kd": self.kd, "rounds": self.rounds, "factors": list(self.factors),
                "frequencies": [asdict(f) | {"saving": f.saving} for f in self.frequencies]}


def table_4_4_mbar() -> tuple[Levels, Levels]:
    """Table 4.4's levels (below, at or above 2.5 bar abs) in mbar, from the controller's own table."""
    lv = levels_from_config(BangBangConfig(table="4.4"))
    return tuple(round(x * 1e3, 6) for x in lv.low), tuple(round(x * 1e3, 6) for x in lv.high)  # type: ignore[return-value]


def with_levels(cfg: ExperimentConfig, levels_mbar: Levels) -> ExperimentConfig:
    return with_updates(cfg, {"controller": {"bangbang": {"table": "custom", **{
        f"{name}_mbar": value for name, value in zip(LEVEL_NAMES, levels_mbar, strict=True)}}}})


def _ordered(lv: Levels) -> bool:
    a, b, c, d, e, f = lv
    return a <= b <= c < 0.0 < d <= e <= f and -c >= MIN_MAGNITUDE_MBAR and d >= MIN_MAGNITUDE_MBAR


def candidates(current: Levels, index: int, factors: Sequence[float]) -> list[Levels]:
    """`current` with level `index` moved by each factor (magnitude, 5 mbar steps), valid ones only."""
    out: list[Levels] = []
    for factor in factors:
        value = round(current[index] * factor / STEP_MBAR) * STEP_MBAR
        if abs(value) > MAX_MAGNITUDE_MBAR or value == current[index]:
            continue
        lv = tuple(value if i == index else x for i, x in enumerate(current))
        if _ordered(lv) and lv not in out:  # type: ignore[arg-type]
            out.append(lv)  # type: ignore[arg-type]
    return out


def _trial(levels: Levels | None, pt: SimPoint) -> LevelsTrial:
    return LevelsTrial(levels, pt.total("exergy_in_j"), pt.rms_error_deg,
                       pt.total("valve_in_ms") + pt.total("valve_out_ms"))


def _start_set(cfg: ExperimentConfig, ps_nm: float) -> tuple[str, Levels]:
    low, high = table_4_4_mbar()
    t0 = muscle_geometry(0.0, joint_params(cfg), 1)[1]
    mean_abs_bar = ps_nm / t0 + cfg.model.pneumatics.atm_bar_abs
    if mean_abs_bar < TABLE_4_4_SWITCH_BAR_ABS:
        return f"below {TABLE_4_4_SWITCH_BAR_ABS:g} bar abs (mean {mean_abs_bar:.2f})", low
    return f"at or above {TABLE_4_4_SWITCH_BAR_ABS:g} bar abs (mean {mean_abs_bar:.2f})", high


def run_bangbang_levels(
    base: ExperimentConfig,
    frequencies_hz: Sequence[float] = TABLE_4_5_FREQUENCIES_HZ,
    rounds: int = ROUNDS,
    factors: Sequence[float] = FACTORS,
    executor: Any = None,
    progress: ProgressFn | None = None,
) -> BangBangLevelsResult:
    rig = rig_conditions(base, base.controller.kp, base.controller.kd)
    runs = {f: experiment_config(rig, f, 20.0) for f in frequencies_hz}
    runs = {f: experiment_config(rig, f, calculated_ps_for(cfg)) for f, cfg in runs.items()}
    starts = {f: _start_set(cfg, cfg.controller.ps_nm) for f, cfg in runs.items()}

    first = [SimTask(cfg) for cfg in runs.values()] + [SimTask(with_levels(runs[f], starts[f][1])) for f in runs]
    pts = map_tasks(executor, SIMULATIONS, first, progress)
    n = len(runs)
    table44 = {f: _trial(None, pts[i]) for i, f in enumerate(runs)}
    current = {f: _trial(starts[f][1], pts[n + i]) for i, f in enumerate(runs)}
    trials = {f: [table44[f], current[f]] for f in runs}

    def admissible(f: float, trial: LevelsTrial) -> bool:
        return trial.rms_error_deg <= table44[f].rms_error_deg

    for _ in range(rounds):
        for index in SEARCH_ORDER:
            batch = [(f, lv) for f in runs for lv in candidates(current[f].levels_mbar, index, factors)]
            if not batch:
                continue
            pts = map_tasks(executor, SIMULATIONS, [SimTask(with_levels(runs[f], lv)) for f, lv in batch], progress)
            for (f, lv), pt in zip(batch, pts, strict=True):
                trial = _trial(lv, pt)
                trials[f].append(trial)
                if admissible(f, trial) and trial.exergy_in_j < current[f].exergy_in_j:
                    current[f] = trial
    best = {f: min((t for t in trials[f] if admissible(f, t)), key=lambda t: t.exergy_in_j) for f in runs}
    return BangBangLevelsResult(
        kp=rig.controller.kp, kd=rig.controller.kd, rounds=rounds, factors=tuple(factors),
        frequencies=[FrequencyLevels(f, runs[f].controller.ps_nm, starts[f][0], table44[f],
                                     trials[f][1], best[f], trials[f]) for f in runs],
    )
