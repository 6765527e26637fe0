"""Stiffness parameter p_s from matched pressure slopes (§3.3, eqs 3.9-3.13; SPEC §8)."""

from __future__ import annotations

import math

import numpy as np

from ppam_core.computed_torque import delta_p_bar, required_torque_nm
from ppam_core.jit import kernel
from ppam_core.joint import JointParams, closed_joint_stiffness, muscle_geometry
from ppam_core.trajectory import TrajectoryParams, desired


@kernel(inline="always")
def required_stiffness(inertia_hat: float, gravity_moment_hat: float, omega: float, theta_des: float) -> float:
    """K-tilde = D-hat omega^2 - M_g-hat cos(theta-tilde): (4.5) with SPEC's signs, cot term dropped."""
    return inertia_hat * omega * omega - gravity_moment_hat * math.cos(theta_des)


def cotangent_stiffness_term(inertia_hat: float, phase_rad: float, phase_accel_rad_s2: float) -> float:
    """The term of (4.4) that (4.5) drops: -3 D-hat phi'' cot(phi) for theta-tilde = A cos(phi)
    (the thesis's -6 omega d11 cotg with phi = omega0 t + omega t^2). It comes from
    K-tilde = (dT/dt) / (dtheta/dt) along the trajectory (T the restoring torque of SPEC §1) and
    is infinite at the turning points, where the velocity is zero; on a pure sine (phi'' = 0)
    it vanishes."""
    return -3.0 * inertia_hat * phase_accel_rad_s2 / math.tan(phase_rad)


@kernel()
def slope_matched_ps(
    jp: JointParams, n: float, p_atm_bar: float, theta: float, torque_nm: float, stiffness: float
) -> tuple[float, float]:
    """(p_s1, p_s2) of (3.12a/b) at theta with V_0 = V, dDelta-p/dtheta from (3.10)."""
    _, t1, dt1, v1, dv1 = muscle_geometry(theta, jp, 1)
    _, t2, dt2, v2, dv2 = muscle_geometry(theta, jp, 2)
    tsum = t1 + t2
    dp = delta_p_bar(torque_nm, t1, t2)
    ddp = (tsum * stiffness - (dt1 + dt2) * torque_nm) / (tsum * tsum)  # (3.10)
    g1 = n / v1 * dv1
    g2 = n / v2 * dv2
    ps1 = ((p_atm_bar + dp) * g1 + ddp) / (dt1 / (t1 * t1) - g1 / t1)  # (3.12a)
    ps2 = ((p_atm_bar - dp) * g2 - ddp) / (dt2 / (t2 * t2) - g2 / t2)  # (3.12b)
    return ps1, ps2


@kernel()
def calculated_ps_nm(
    jp: JointParams, n: float, p_atm_bar: float, inertia_hat: float, gravity_moment_hat: float,
    tp: TrajectoryParams, t_start_s: float, span_s: float, points: int,
) -> float:
    """(3.13): mean of both muscles' p_s over `points` equally spaced times of the desired motion."""
    total = 0.0
    for i in range(points):
        t = t_start_s + span_s * i / points
        theta, _, accel, omega = desired(tp, t)
        torque = required_torque_nm(inertia_hat, gravity_moment_hat, theta, accel)
        k = required_stiffness(inertia_hat, gravity_moment_hat, omega, theta)
        ps1, ps2 = slope_matched_ps(jp, n, p_atm_bar, theta, torque, k)
        total += ps1 + ps2
    return total / (2.0 * points)


def linearised_natural_frequency_hz(
    jp: JointParams, n: float, p_atm_bar: float, inertia: float, gravity_moment: float,
    ps_nm: float, theta_rad: float = 0.0,
) -> float:
    """Small-oscillation frequency about theta with both muscles closed at the delta-p pressures.

    D delta-theta'' = -(K + M_g cos theta) delta-theta, K from (2.16).
    """
    _, t1, _, v1, _ = muscle_geometry(theta_rad, jp, 1)
    _, t2, _, v2, _ = muscle_geometry(theta_rad, jp, 2)
    dp = delta_p_bar(required_torque_nm(inertia, gravity_moment, theta_rad, 0.0), t1, t2)
    p1, p2 = ps_nm / t1 + dp, ps_nm / t2 - dp
    k = closed_joint_stiffness(theta_rad, jp, n, p_atm_bar, p1, p2, v1, v2)
    w2 = (k + gravity_moment * np.cos(theta_rad)) / inertia
    return math.sqrt(max(w2, 0.0)) / (2.0 * math.pi)
