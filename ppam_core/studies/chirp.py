"""Simulations 2-3 of §4.2.2.2 on a chirp: constant against online p_s (Figures 4.9-4.14).

A sine whose frequency rises linearly 1.5 -> 2 Hz is tracked once with a constant p_s of
21 Nm and once with p_s computed online every sample (SPEC §8 mode 3). Figure 4.14 repeats the
online run with a deliberate fractional error on the online p_s (`deviation.ps`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.params import calculated_ps_for, resolve
from ppam_core.stiffness import cotangent_stiffness_term, required_stiffness
from ppam_core.studies.executor import ProgressFn, map_tasks
from ppam_core.studies.runs import SimPoint, SimTask, run_simulation
from ppam_core.studies.thesis import CHIRP_CONSTANT_PS_NM
from ppam_core.trajectory import desired, phase

START_HZ = 1.5
END_HZ = 2.0
# The thesis's Figure 4.9 finds the constant 21 Nm (its 1.75 Hz p_s) fitting around t = 2.2-3 s
# and needing 4 exhausts above 1.92 Hz: a sweep of about 5 s, shown over about 6 s.
SWEEP_S = 5.0
DURATION_S = 6.0
ENERGY_START_S = 0.5  # count the whole sweep but the first settling half second
PS_ERRORS = (-0.2, -0.1, 0.1, 0.2)  # deliberate fractional errors on the online p_s (Figure 4.14)
REFERENCE_CURVE_POINTS = 11  # calculated constant p_s of pure sines across the sweep (Figure 4.13)


@dataclass(frozen=True)
class ChirpCase:
    label: str
    ps_mode: str
    ps_error: float
    ps_mean_nm: float
    accumulated: dict[str, dict[str, float]]  # over the accounting window
    per_period: dict[str, dict[str, float]]
    rms_error_deg: float
    max_error_deg: float


@dataclass(frozen=True)
class ChirpResult:
    start_hz: float
    end_hz: float
    sweep_s: float
    cases: list[ChirpCase]
    exhaust_ratio_constant_over_online: float
    inlet_ratio_constant_over_online: float
    # (frequency_hz, calculated p_s of a pure sine at that frequency), Figure 4.13's reference
    sine_ps_curve: list[tuple[float, float]]
    records: dict[str, np.ndarray] = field(repr=False)  # label -> records (COLUMNS)
    # Figure 4.10 over the sweep: t_s, with_cot (4.4), cot_term, without_cot (4.5), in Nm/rad
    stiffness: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def case(self, label: str) -> ChirpCase:
        return next(c for c in self.cases if c.label == label)

    def to_json(self) -> dict[str, Any]:
        return {
            "start_hz": self.start_hz, "end_hz": self.end_hz, "sweep_s": self.sweep_s,
            "constant_ps_nm": CHIRP_CONSTANT_PS_NM,
            "exhaust_ratio_constant_over_online": self.exhaust_ratio_constant_over_online,
            "inlet_ratio_constant_over_online": self.inlet_ratio_constant_over_online,
            "cases": [c.__dict__ for c in self.cases],
            "sine_ps_curve": [{"frequency_hz": f, "ps_calculated_nm": p} for f, p in self.sine_ps_curve],
            "figure_4_10": {"without_cot_nm_rad": [float(self.stiffness["without_cot"].min()),
                                                   float(self.stiffness["without_cot"].max())]}
            if self.stiffness else None,
        }


def chirp_config(base: ExperimentConfig, ps_mode: str, ps_error: float = 0.0) -> ExperimentConfig:
    return with_updates(base, {
        "trajectory": {"kind": "chirp", "frequency_hz": START_HZ, "frequency_end_hz": END_HZ, "sweep_s": SWEEP_S},
        "run": {"duration_s": DURATION_S},
        "energy": {"start_s": ENERGY_START_S},
        "controller": {"ps_mode": ps_mode, "ps_nm": CHIRP_CONSTANT_PS_NM},
        "deviation": {"ps": ps_error},
    })


def case_label(ps_mode: str, ps_error: float) -> str:
    if ps_mode == "constant":
        return f"constant {CHIRP_CONSTANT_PS_NM:g} Nm"
    return "online" if ps_error == 0.0 else f"online {ps_error * 100:+.0f} %"


def instantaneous_frequency_hz(t_s: np.ndarray, start_hz: float, end_hz: float, sweep_s: float) -> np.ndarray:
    """SPEC §9: linear from start to end over the sweep, then held."""
    return start_hz + (end_hz - start_hz) * np.clip(t_s / sweep_s, 0.0, 1.0)


def stiffness_course(cfg: ExperimentConfig, sample_time_s: float = 0.002) -> dict[str, np.ndarray]:
    """Figure 4.10: the required stiffness of the chirp with the cotangent term (4.4), the term
    itself and without it (4.5, what the online p_s uses), at every sample of the sweep."""
    cp = resolve(cfg).controller
    tp = cp.trajectory
    t = np.arange(0.0, tp.sweep_s, sample_time_s) + sample_time_s / 2  # off the cot's poles at t = 0
    without, cot = np.empty_like(t), np.empty_like(t)
    for i, ti in enumerate(t):
        phi, dphi, ddphi = phase(tp, ti)
        theta = desired(tp, ti)[0]
        without[i] = required_stiffness(cp.inertia_hat, cp.gravity_moment_hat, dphi, theta)
        cot[i] = cotangent_stiffness_term(cp.inertia_hat, phi, ddphi)
    return {"t_s": t, "with_cot": without + cot, "cot_term": cot, "without_cot": without}


def _ratio(num: float, den: float) -> float:
    return num / den if den > 0.0 else float("inf")


def run_chirp(
    base: ExperimentConfig,
    ps_errors: Sequence[float] = PS_ERRORS,
    executor: Any = None,
    progress: ProgressFn | None = None,
) -> ChirpResult:
    variants = [("constant", 0.0), ("online", 0.0)] + [("online", float(e)) for e in ps_errors]
    tasks = [SimTask(chirp_config(base, mode, err), keep_records=True) for mode, err in variants]
    points: list[SimPoint] = map_tasks(executor, run_simulation, tasks, progress, chunk_size=1)
    cases, records = [], {}
    for (mode, err), pt in zip(variants, points, strict=True):
        label = case_label(mode, err)
        scale = pt.periods
        accumulated = {q: {k: v * scale for k, v in row.items()} for q, row in pt.per_period.items()}
        cases.append(ChirpCase(label, mode, err, pt.ps_mean_nm, accumulated, pt.per_period,
                               pt.rms_error_deg, pt.max_error_deg))
        records[label] = pt.records
    const, online = cases[0], cases[1]
    frequencies = np.linspace(START_HZ, END_HZ, REFERENCE_CURVE_POINTS)
    sine_base = with_updates(base, {"trajectory": {"kind": "sine"}})
    curve = [(float(f), calculated_ps_for(with_updates(sine_base, {"trajectory": {"frequency_hz": float(f)}})))
             for f in frequencies]
    return ChirpResult(
        start_hz=START_HZ, end_hz=END_HZ, sweep_s=SWEEP_S, cases=cases,
        exhaust_ratio_constant_over_online=_ratio(const.per_period["valve_out_ms"]["total"],
                                                  online.per_period["valve_out_ms"]["total"]),
        inlet_ratio_constant_over_online=_ratio(const.per_period["valve_in_ms"]["total"],
                                                online.per_period["valve_in_ms"]["total"]),
        sine_ps_curve=curve, records=records, stiffness=stiffness_course(chirp_config(base, "online")),
    )
