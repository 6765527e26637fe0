"""The inverted pendulum (L1574: "the same investigation should be done on an inverted pendulum").

Gravity now destabilises (M_g sin theta pushes away from 0). The thesis's investigation of
Table 4.3 is repeated: a sine of 5 deg at each frequency, a constant p_s swept over a grid, the
simulation's ideal sensors; per frequency the calculated p_s of (3.13) (which now adds M_g to
the required stiffness, K-tilde = D-hat omega^2 + |M_g| cos theta), the p_s of least inlet
exergy, and the tracking there. Which p_s hold it: the closed-muscle joint is statically stable
when its stiffness exceeds |M_g| (the linearised natural frequency is real); the least such p_s
on the grid is reported, and for each servo-gain pair whether the controlled pendulum stays
within 2 deg of the trajectory at every p_s of the grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.params import calculated_ps_for, joint_params
from ppam_core.pendulum import pendulum_model
from ppam_core.stiffness import linearised_natural_frequency_hz
from ppam_core.studies.executor import ProgressFn, map_tasks
from ppam_core.studies.grids import TABLE_4_5_FREQUENCIES_HZ
from ppam_core.studies.runs import SIMULATIONS, SimTask
from ppam_core.studies.sweep import ps_grid_nm

PS_RANGE_NM = (8.0, 52.0, 4.0)
GAINS = ((400.0, 40.0), (100.0, 10.0), (0.0, 0.0))  # default, soft, feed-forward and stiffness alone
HOLD_MAX_ERROR_DEG = 2.0
GAIN_TEST_HZ = 1.75


@dataclass(frozen=True)
class InvertedPoint:
    ps_nm: float
    exergy_in_j: float  # per period
    valve_ms: float
    rms_error_deg: float
    max_error_deg: float
    closed_frequency_hz: float  # linearised, 0 = statically unstable with the muscles closed


@dataclass(frozen=True)
class InvertedFrequency:
    frequency_hz: float
    ps_calculated_nm: float
    ps_calculated_upright_nm: float  # the same trajectory on the hanging pendulum
    ps_optimal_nm: float
    points: list[InvertedPoint]


@dataclass(frozen=True)
class GainHold:
    kp: float
    kd: float
    held_ps_nm: list[float]  # grid p_s at which the max error stays within HOLD_MAX_ERROR_DEG
    worst_max_error_deg: float


@dataclass(frozen=True)
class InvertedResult:
    frequencies: list[InvertedFrequency]
    gains: list[GainHold]
    least_stable_ps_nm: float | None  # the least grid p_s whose closed-muscle joint is statically stable

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def inverted_config(base: ExperimentConfig, frequency_hz: float, ps_nm: float,
                    kp: float | None = None, kd: float | None = None) -> ExperimentConfig:
    controller: dict[str, Any] = {"ps_mode": "constant", "ps_nm": ps_nm}
    if kp is not None:
        controller |= {"kp": kp, "kd": kd}
    return with_updates(base, {"model": {"pendulum": {"inverted": True}},
                               "trajectory": {"kind": "sine", "frequency_hz": frequency_hz, "amplitude_deg": 5.0},
                               "controller": controller})


def _closed_hz(cfg: ExperimentConfig, ps_nm: float) -> float:
    pm = pendulum_model(cfg.model.pendulum)
    pn = cfg.model.pneumatics
    return linearised_natural_frequency_hz(joint_params(cfg), pn.polytropic_n, pn.atm_bar_abs,
                                           pm.inertia_kgm2, pm.gravity_moment_nm, ps_nm)


def run_inverted(
    base: ExperimentConfig,
    frequencies_hz: Sequence[float] = TABLE_4_5_FREQUENCIES_HZ,
    ps_range_nm: tuple[float, float, float] = PS_RANGE_NM,
    gains: Sequence[tuple[float, float]] = GAINS,
    executor: Any = None,
    progress: ProgressFn | None = None,
) -> InvertedResult:
    ps_values = ps_grid_nm(*ps_range_nm)
    sweep = [inverted_config(base, f, ps) for f in frequencies_hz for ps in ps_values]
    gain_runs = [inverted_config(base, GAIN_TEST_HZ, ps, kp, kd) for kp, kd in gains for ps in ps_values]
    pts = map_tasks(executor, SIMULATIONS, [SimTask(c) for c in sweep + gain_runs], progress)
    n = len(ps_values)
    closed = {ps: _closed_hz(sweep[0], ps) for ps in ps_values}
    freqs = []
    for i, f in enumerate(frequencies_hz):
        chunk = pts[i * n:(i + 1) * n]
        points = [InvertedPoint(ps, pt.total("exergy_in_j"), pt.total("valve_in_ms") + pt.total("valve_out_ms"),
                                pt.rms_error_deg, pt.max_error_deg, closed[ps]) for ps, pt in zip(ps_values, chunk, strict=True)]
        tracked = [p for p in points if p.max_error_deg <= HOLD_MAX_ERROR_DEG] or points
        best = min(tracked, key=lambda p: p.exergy_in_j)
        upright = with_updates(sweep[i * n], {"model": {"pendulum": {"inverted": False}}})
        freqs.append(InvertedFrequency(f, calculated_ps_for(sweep[i * n]), calculated_ps_for(upright), best.ps_nm, points))
    holds = []
    first = len(sweep)
    for k, (kp, kd) in enumerate(gains):
        chunk = pts[first + k * n:first + (k + 1) * n]
        held = [ps for ps, pt in zip(ps_values, chunk, strict=True) if pt.max_error_deg <= HOLD_MAX_ERROR_DEG]
        holds.append(GainHold(kp, kd, held, max(pt.max_error_deg for pt in chunk)))
    stable = [ps for ps in ps_values if closed[ps] > 0.0]
    return InvertedResult(freqs, holds, min(stable) if stable else None)
