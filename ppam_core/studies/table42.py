"""Simulation 1 of §4.2.2.2: the importance of a suitable stiffness (Table 4.2, Figures 4.4-4.7).

A 2 Hz, 5 deg sine is tracked with a constant p_s of 16 and of 32 Nm; per period of the
regime we report air mass, exergy and valve action per muscle. The same two p_s are also
closed at their equilibrium pressures, displaced to +5 deg and let go (Figure 4.4) to show the
closed-muscle oscillation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.records import COLUMNS
from ppam_core.studies.executor import ProgressFn, map_tasks
from ppam_core.studies.runs import SimPoint, SimTask, longest_idle_s, run_simulation
from ppam_core.studies.thesis import FIGURE_4_7_ERROR_MBAR, TABLE_4_2

TABLE_PS_NM = (16.0, 32.0)
FREQUENCY_HZ = 2.0
AMPLITUDE_DEG = 5.0
FREE_DURATION_S = 1.0  # Figure 4.4 shows about one period of the unactuated motion


@dataclass(frozen=True)
class Table42Case:
    ps_nm: float
    periods: float
    per_period: dict[str, dict[str, float]]
    thesis: dict[str, dict[str, float]] | None
    rms_error_deg: float
    max_error_deg: float
    idle_m1_s: list[tuple[float, float]]  # muscle 1's longest stretches without valve action, first period left out
    p1_error_near_mbar: float  # largest |required - actual| of muscle 1 within 0.1 s of FIGURE_4_7_ERROR_MBAR's time


@dataclass(frozen=True)
class Table42Result:
    cases: list[Table42Case]
    # time series for the figures, not part of the JSON: p_s -> records (COLUMNS)
    tracked_records: dict[float, np.ndarray] = field(repr=False)
    free_records: dict[float, np.ndarray] = field(repr=False)

    def to_json(self) -> dict[str, Any]:
        return {"frequency_hz": FREQUENCY_HZ, "amplitude_deg": AMPLITUDE_DEG, "cases": [
            {
                "ps_nm": c.ps_nm, "periods": c.periods, "per_period": c.per_period, "thesis": c.thesis,
                "relative_difference": relative_differences(c.per_period, c.thesis),
                "rms_error_deg": c.rms_error_deg, "max_error_deg": c.max_error_deg,
                "idle_m1_s": c.idle_m1_s, "p1_error_near_4_75_s_mbar": c.p1_error_near_mbar,
            }
            for c in self.cases
        ]}


def relative_differences(
    ours: dict[str, dict[str, float]], thesis: dict[str, dict[str, float]] | None
) -> dict[str, dict[str, float]] | None:
    """(ours - thesis) / thesis per quantity and column; None without a thesis value."""
    if thesis is None:
        return None
    return {q: {k: (ours[q][k] - v) / v for k, v in row.items() if v} for q, row in thesis.items()}


def tracked_config(base: ExperimentConfig, ps_nm: float) -> ExperimentConfig:
    return with_updates(base, {
        "trajectory": {"kind": "sine", "frequency_hz": FREQUENCY_HZ, "amplitude_deg": AMPLITUDE_DEG},
        "controller": {"ps_mode": "constant", "ps_nm": ps_nm},
    })


def free_config(base: ExperimentConfig, ps_nm: float) -> ExperimentConfig:
    """Every valve closed from t = 0; the run starts from `displaced_closed_state` (Figure 4.4)."""
    cfg = tracked_config(base, ps_nm)
    return with_updates(cfg, {
        "trajectory": {"release_s": 0.0, "approach_s": 0.0, "hold_s": 0.0},
        "run": {"duration_s": FREE_DURATION_S}, "energy": {"start_s": 0.0},
    })


def _records(pt: SimPoint) -> np.ndarray:
    if pt.records is None:
        raise ValueError("a Table 4.2 run came back without its records")
    return pt.records


def _p1_error_near_mbar(records: np.ndarray, half_width_s: float = 0.1) -> float:
    t = records[:, COLUMNS.index("t_s")]
    at = FIGURE_4_7_ERROR_MBAR[0]
    near = np.abs(t - at) <= half_width_s
    err = records[near, COLUMNS.index("p1_des_bar")] - records[near, COLUMNS.index("p1_bar")]
    return float(np.abs(err).max() * 1e3)


def run_table42(
    base: ExperimentConfig,
    ps_values_nm: Sequence[float] = TABLE_PS_NM,
    executor: Any = None,
    progress: ProgressFn | None = None,
) -> Table42Result:
    ps_values = [float(p) for p in ps_values_nm]
    tasks = [SimTask(tracked_config(base, ps), keep_records=True) for ps in ps_values]
    tasks += [SimTask(free_config(base, ps), keep_records=True, displaced_closed_start=True) for ps in ps_values]
    points: list[SimPoint] = map_tasks(executor, run_simulation, tasks, progress, chunk_size=1)
    tracked, free = points[: len(ps_values)], points[len(ps_values) :]
    cases = [
        Table42Case(ps, pt.periods, pt.per_period, TABLE_4_2.get(ps), pt.rms_error_deg, pt.max_error_deg,
                    longest_idle_s(_records(pt), 1, 1.0 / FREQUENCY_HZ), _p1_error_near_mbar(_records(pt)))
        for ps, pt in zip(ps_values, tracked, strict=True)
    ]
    return Table42Result(
        cases,
        tracked_records={ps: pt.records for ps, pt in zip(ps_values, tracked, strict=True)},
        free_records={ps: pt.records for ps, pt in zip(ps_values, free, strict=True)},
    )
