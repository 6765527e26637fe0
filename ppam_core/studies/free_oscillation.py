"""Unactuated oscillation after closing the muscles (Figure 4.21; Figure 4.4 is its t = 0 case).

A sine (1.75 Hz by default, as for Figure 4.21) is tracked with a constant p_s; at `release_s`
every valve closes and the pendulum swings on the air enclosed in the muscles. We measure the
base frequency over the first two free periods and set it beside the linearised closed-muscle
natural frequency at the delta-p pressures of that p_s (SPEC §8).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.params import calculated_ps_for, joint_params
from ppam_core.pendulum import pendulum_model
from ppam_core.stiffness import linearised_natural_frequency_hz
from ppam_core.studies.executor import ProgressFn, map_tasks
from ppam_core.studies.runs import SimPoint, SimTask, run_simulation
from ppam_core.studies.thesis import FIGURE_4_21_HZ

TRAJECTORY_HZ = 1.75
DEFAULT_PS_NM = (6.0, 8.0, 10.0, 13.0, 16.0, 19.0, 23.0, 26.0, 30.0, 32.0, 35.0, 40.0)
PLOTTED_PS_NM = (10.0, 19.0, 30.0)  # the three of Figure 4.21
RELEASE_S = 10.0  # "after a controlled period of 10 seconds"
OBSERVE_S = 2.5  # enough for two free periods down to ~1 Hz
MEASURED_PERIODS = 2


@dataclass(frozen=True)
class FreeOscillationCase:
    ps_nm: float
    measured_hz: float  # NaN when fewer than two periods were seen
    linearised_hz: float
    thesis_hz: float | None  # physical pendulum, Figure 4.21
    amplitude_deg: float  # half the peak-to-peak swing in the measured window


@dataclass(frozen=True)
class FreeOscillationResult:
    trajectory_hz: float
    release_s: float
    ps_calculated_nm: float  # p_s of (3.13) for the tracked trajectory
    cases: list[FreeOscillationCase]
    records: dict[float, np.ndarray] = field(repr=False)  # plotted p_s -> records (COLUMNS)

    def to_json(self) -> dict[str, Any]:
        return {
            "trajectory_hz": self.trajectory_hz, "release_s": self.release_s,
            "ps_calculated_nm": self.ps_calculated_nm,
            "cases": [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in c.__dict__.items()}
                      for c in self.cases],
        }


def free_config(base: ExperimentConfig, ps_nm: float, trajectory_hz: float, release_s: float) -> ExperimentConfig:
    return with_updates(base, {
        "trajectory": {"kind": "sine", "frequency_hz": trajectory_hz, "release_s": release_s},
        "controller": {"ps_mode": "constant", "ps_nm": ps_nm},
        "run": {"duration_s": release_s + OBSERVE_S},
        "energy": {"start_s": min(base.energy.start_s, release_s)},
    })


def crossing_times_s(t_s: np.ndarray, x: np.ndarray, level: float) -> np.ndarray:
    """Times where x crosses `level` (either direction), linearly interpolated between samples."""
    d = x - level
    idx = np.nonzero(np.signbit(d[:-1]) != np.signbit(d[1:]))[0]
    frac = d[idx] / (d[idx] - d[idx + 1])
    return t_s[idx] + frac * (t_s[idx + 1] - t_s[idx])


def measured_frequency_hz(t_s: np.ndarray, theta_rad: np.ndarray, periods: int = MEASURED_PERIODS) -> tuple[float, float]:
    """(base frequency over the first `periods` periods, amplitude in deg) of a free swing.

    The swing's centre is taken midway between its extremes over the window; 2 * periods + 1
    successive crossings of it span `periods` full periods.
    """
    centre = 0.5 * (theta_rad.max() + theta_rad.min())
    amplitude_deg = math.degrees(0.5 * (theta_rad.max() - theta_rad.min()))
    crossings = crossing_times_s(t_s, theta_rad, centre)
    needed = 2 * periods + 1
    if crossings.size < needed:
        return float("nan"), amplitude_deg
    return periods / float(crossings[needed - 1] - crossings[0]), amplitude_deg


def linearised_hz(cfg: ExperimentConfig, ps_nm: float) -> float:
    pm = pendulum_model(cfg.model.pendulum)
    pn = cfg.model.pneumatics
    return linearised_natural_frequency_hz(
        joint_params(cfg), pn.polytropic_n, pn.atm_bar_abs, pm.inertia_kgm2, pm.gravity_moment_nm, ps_nm
    )


def run_free_oscillation(
    base: ExperimentConfig,
    ps_values_nm: Sequence[float] = DEFAULT_PS_NM,
    trajectory_hz: float = TRAJECTORY_HZ,
    release_s: float = RELEASE_S,
    plotted_ps_nm: Sequence[float] = PLOTTED_PS_NM,
    executor: Any = None,
    progress: ProgressFn | None = None,
) -> FreeOscillationResult:
    ps_values = sorted({float(p) for p in ps_values_nm} | {float(p) for p in plotted_ps_nm})
    configs = [free_config(base, ps, trajectory_hz, release_s) for ps in ps_values]
    tasks = [SimTask(c, keep_records=ps in plotted_ps_nm) for c, ps in zip(configs, ps_values, strict=True)]
    points: list[SimPoint] = map_tasks(executor, run_and_measure_free_swing, tasks, progress)
    cases, records = [], {}
    for ps, cfg, (pt, measured, amplitude) in zip(ps_values, configs, points, strict=True):
        cases.append(FreeOscillationCase(ps, measured, linearised_hz(cfg, ps), FIGURE_4_21_HZ.get(ps), amplitude))
        if pt.records is not None:
            records[ps] = pt.records
    return FreeOscillationResult(
        trajectory_hz=trajectory_hz, release_s=release_s,
        ps_calculated_nm=calculated_ps_for(with_updates(base, {"trajectory": {"kind": "sine",
                                                                              "frequency_hz": trajectory_hz}})),
        cases=cases, records=records,
    )


def run_and_measure_free_swing(task: SimTask) -> tuple[SimPoint, float, float]:
    """Measure in the worker, so the full time series only travels back for plotted runs."""
    full = SimTask(task.config, keep_records=True)
    pt = run_simulation(full)
    t = pt.column("t_s")
    after = t >= task.config.trajectory.release_s
    measured, amplitude = measured_frequency_hz(t[after], pt.column("theta_rad")[after])
    if not task.keep_records:
        pt = dataclasses.replace(pt, records=None)
    return pt, measured, amplitude
