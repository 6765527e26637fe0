"""Desired joint trajectories (§2.4, §4.3.1, eq 4.2 corrected in SPEC §9)."""

from __future__ import annotations

import math
from typing import NamedTuple

from ppam_core.jit import kernel

SINE, CHIRP = 0, 1


class TrajectoryParams(NamedTuple):
    kind: int
    amplitude_rad: float
    offset_rad: float
    f0_hz: float
    f1_hz: float
    sweep_s: float
    initial_rad: float
    approach_s: float
    hold_s: float
    release_s: float  # inf = never


@kernel(inline="always")
def phase(tp: TrajectoryParams, t: float) -> tuple[float, float, float]:
    """Phase, its rate (the instantaneous angular frequency) and its acceleration, t counted
    from the start of the motion (after approach and hold)."""
    if tp.kind == SINE:
        w = 2.0 * math.pi * tp.f0_hz
        return w * t, w, 0.0
    k = (tp.f1_hz - tp.f0_hz) / tp.sweep_s
    if t <= tp.sweep_s:
        return 2.0 * math.pi * (tp.f0_hz * t + 0.5 * k * t * t), 2.0 * math.pi * (tp.f0_hz + k * t), 2.0 * math.pi * k
    end = 2.0 * math.pi * (tp.f0_hz * tp.sweep_s + 0.5 * k * tp.sweep_s**2)
    return end + 2.0 * math.pi * tp.f1_hz * (t - tp.sweep_s), 2.0 * math.pi * tp.f1_hz, 0.0


@kernel()
def desired(tp: TrajectoryParams, t: float) -> tuple[float, float, float, float]:
    """(theta, theta_dot, theta_ddot, omega): the desired motion and its angular frequency.

    theta = offset + A cos(phase) starts at rest (SPEC §9). With an approach, a quintic brings
    the pendulum from its rest angle to the start point with zero velocity and acceleration at
    both ends, then holds (Figure 4.18); omega is 0 there.
    """
    start = tp.offset_rad + tp.amplitude_rad
    if t < tp.approach_s:
        s = t / tp.approach_s
        span = start - tp.initial_rad
        pos = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
        vel = 30.0 * s * s * (1.0 - s) ** 2 / tp.approach_s
        acc = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / tp.approach_s**2
        return tp.initial_rad + span * pos, span * vel, span * acc, 0.0
    if t < tp.approach_s + tp.hold_s:
        return start, 0.0, 0.0, 0.0
    tau = t - tp.approach_s - tp.hold_s
    phi, dphi, ddphi = phase(tp, tau)
    c, s = math.cos(phi), math.sin(phi)
    a = tp.amplitude_rad
    return tp.offset_rad + a * c, -a * s * dphi, -a * (c * dphi * dphi + s * ddphi), dphi


@kernel()
def in_motion(tp: TrajectoryParams, t: float) -> bool:
    return t >= tp.approach_s + tp.hold_s


def periods_between(tp: TrajectoryParams, t_start_s: float, t_end_s: float) -> float:
    """Number of periods of the desired trajectory between two times (phase advance / 2 pi)."""
    def cycles(t: float) -> float:
        tau = max(0.0, t - tp.approach_s - tp.hold_s)
        return phase(tp, tau)[0] / (2.0 * math.pi)

    return cycles(t_end_s) - cycles(t_start_s)
