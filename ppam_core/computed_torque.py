"""Computed-torque tracking law with PID and integrator (§3.2, eq 3.5) and the delta-p unit (3.6-3.8)."""

from __future__ import annotations

import math

from ppam_core.jit import kernel


@kernel(inline="always")
def required_torque_nm(
    inertia_hat: float, gravity_moment_hat: float, theta: float, accel_ff: float
) -> float:
    """T-tilde = -(D-hat u + M_g-hat sin theta): the restoring torque that makes theta'' = u (SPEC §7)."""
    return -(inertia_hat * accel_ff + gravity_moment_hat * math.sin(theta))


@kernel(inline="always")
def servo_acceleration(
    kp: float, kd: float, ki: float, theta_des: float, omega_des: float, accel_des: float,
    theta: float, omega: float, error_integral: float,
) -> float:
    """u of (3.4): feedforward acceleration plus PID on the tracking error."""
    return accel_des + kd * (omega_des - omega) + kp * (theta_des - theta) + ki * error_integral


@kernel(inline="always")
def delta_p_bar(torque_nm: float, t1: float, t2: float) -> float:
    """(3.8)."""
    return torque_nm / (t1 + t2)


@kernel(inline="always")
def desired_pressures_bar(ps_nm: float, dp_bar: float, t1: float, t2: float, p_max_bar: float) -> tuple[float, float]:
    """(3.6) clamped to [0, p_max] gauge."""
    p1 = min(max(ps_nm / t1 + dp_bar, 0.0), p_max_bar)
    p2 = min(max(ps_nm / t2 - dp_bar, 0.0), p_max_bar)
    return p1, p2
