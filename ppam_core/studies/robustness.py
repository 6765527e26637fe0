"""§4.2.1: the tracking controller with a perfect and with a deviating model (Figures 4.1-4.3).

2 Hz, 5 deg, constant p_s = 20 Nm. The erroneous controller model has 10 % error on the
inertia, 7.5 % on the centres of gravity and 5 % on the masses and the force function.
Figure 4.2 splits the required torque into its model-based part -(D-hat theta-tilde'' +
M_g-hat sin theta) and the servo part, the rest of (3.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppam_core.computed_torque import required_torque_nm
from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.params import trajectory_params
from ppam_core.pendulum import estimated_model
from ppam_core.records import COLUMNS
from ppam_core.studies.executor import ProgressFn, map_tasks
from ppam_core.studies.runs import SimPoint, SimTask, longest_idle_s, run_simulation
from ppam_core.studies.thesis import ROBUSTNESS_DEVIATION
from ppam_core.trajectory import desired

FREQUENCY_HZ = 2.0
AMPLITUDE_DEG = 5.0
PS_NM = 20.0
FIGURE_4_3_FROM_S = 0.5  # the thesis's Figure 4.3 leaves out the settling start as well


@dataclass(frozen=True)
class RobustnessCase:
    label: str
    deviation: dict[str, float]
    rms_error_deg: float
    max_error_deg: float
    torque_rms_gap_nm: float  # RMS of required minus applied torque (Figure 4.2)
    servo_rms_nm: float  # RMS of the servo part of the required torque
    per_period: dict[str, dict[str, float]]
    idle_m1_s: list[tuple[float, float]]  # muscle 1's longest stretches without valve action (Figure 4.3)


@dataclass(frozen=True)
class TorqueParts:
    model_nm: np.ndarray
    servo_nm: np.ndarray


@dataclass(frozen=True)
class RobustnessResult:
    cases: list[RobustnessCase]
    records: dict[str, np.ndarray] = field(repr=False)
    torque_parts: dict[str, TorqueParts] = field(repr=False)

    def to_json(self) -> dict[str, Any]:
        return {"frequency_hz": FREQUENCY_HZ, "amplitude_deg": AMPLITUDE_DEG, "ps_nm": PS_NM,
                "cases": [c.__dict__ for c in self.cases]}


def robustness_config(base: ExperimentConfig, deviation: dict[str, float]) -> ExperimentConfig:
    full = {"inertia": 0.0, "cog": 0.0, "mass": 0.0, "force": 0.0} | deviation
    return with_updates(base, {
        "trajectory": {"kind": "sine", "frequency_hz": FREQUENCY_HZ, "amplitude_deg": AMPLITUDE_DEG},
        "controller": {"ps_mode": "constant", "ps_nm": PS_NM},
        "deviation": full,
    })


def torque_parts(cfg: ExperimentConfig, records: np.ndarray) -> TorqueParts:
    """Model-based and servo parts of the required torque T-tilde = -(D-hat u + M_g-hat sin theta)."""
    est = estimated_model(cfg.model.pendulum, cfg.deviation)
    tp = trajectory_params(cfg)
    t = records[:, COLUMNS.index("t_s")]
    theta = records[:, COLUMNS.index("theta_rad")]
    accel_des = np.array([desired(tp, float(ti))[2] for ti in t])
    model = np.array([required_torque_nm(est.inertia_kgm2, est.gravity_moment_nm, float(th), float(a))
                      for th, a in zip(theta, accel_des, strict=True)])
    servo = records[:, COLUMNS.index("torque_des_nm")] - model
    return TorqueParts(model, servo)


def _rms(x: np.ndarray) -> float:
    return float(math.sqrt(np.mean(x**2))) if x.size else 0.0


def run_robustness(base: ExperimentConfig, executor: Any = None, progress: ProgressFn | None = None) -> RobustnessResult:
    variants = [("perfect model", {}), ("erroneous model", dict(ROBUSTNESS_DEVIATION))]
    configs = [robustness_config(base, dev) for _, dev in variants]
    points: list[SimPoint] = map_tasks(
        executor, run_simulation, [SimTask(c, keep_records=True) for c in configs], progress, chunk_size=1
    )
    cases, records, parts = [], {}, {}
    for (label, _), cfg, pt in zip(variants, configs, points, strict=True):
        rec = pt.records
        tq = torque_parts(cfg, rec)
        regime = rec[:, COLUMNS.index("t_s")] >= cfg.energy.start_s
        gap = rec[regime, COLUMNS.index("torque_des_nm")] - rec[regime, COLUMNS.index("torque_nm")]
        cases.append(RobustnessCase(
            label=label, deviation={k: getattr(cfg.deviation, k) for k in ("inertia", "cog", "mass", "force")},
            rms_error_deg=pt.rms_error_deg, max_error_deg=pt.max_error_deg,
            torque_rms_gap_nm=_rms(gap), servo_rms_nm=_rms(tq.servo_nm[regime]), per_period=pt.per_period,
            idle_m1_s=longest_idle_s(rec, 1, FIGURE_4_3_FROM_S),
        ))
        records[label] = rec
        parts[label] = tq
    return RobustnessResult(cases, records, parts)
