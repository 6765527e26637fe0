"""Antagonistic joint kinematics (§2.2.2.2, eqs 2.4-2.11) and closed-muscle stiffness (2.12-2.16).

Conventions (SPEC §1): muscle 1 lengthens as theta grows; T = p1*t1 - p2*t2 is restoring.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from ppam_core.jit import kernel
from ppam_core.muscle import (
    force_function,
    force_function_slope,
    volume_function,
    volume_function_slope,
)


class JointParams(NamedTuple):
    l0_m: float
    b1_m: float
    b2_m: float
    lb_m: float
    d1_m: float
    d2_m: float
    sin_alpha1: float
    cos_alpha1: float
    sin_alpha2: float
    cos_alpha2: float
    eps_c_pct: float
    length_c1_m: float  # |B1D1| at theta_c = 0
    length_c2_m: float
    force_scale: float  # model.muscle.force_scale; times 1 + deviation.force for the controller's model
    dead_volume_m3: float
    volume_scale: float  # the muscle's own volume (2.3) over the fit's; 1 = Table 2.2


@kernel(inline="always")
def _rod(sin_theta: float, cos_theta: float, jp: JointParams, muscle: int) -> tuple[float, float, float]:
    """|B_iD_i| and its first two angle derivatives (2.6, 2.7); r_i = |d|B_iD_i|/dtheta| (2.10).

    Takes sin/cos of theta so the plant evaluates the trigonometry once for both muscles.
    """
    if muscle == 1:
        sa, ca = jp.sin_alpha1, jp.cos_alpha1
        s = sa * cos_theta - ca * sin_theta  # sin(alpha1 - theta)
        c = ca * cos_theta + sa * sin_theta
        x = jp.b1_m - jp.d1_m * s
        y = jp.lb_m + jp.d1_m * c
        dx, dy = jp.d1_m * c, jp.d1_m * s
        ddx, ddy = jp.d1_m * s, -jp.d1_m * c
    else:
        sa, ca = jp.sin_alpha2, jp.cos_alpha2
        s = sa * cos_theta + ca * sin_theta  # sin(alpha2 + theta)
        c = ca * cos_theta - sa * sin_theta
        x = jp.d2_m * s - jp.b2_m
        y = jp.lb_m + jp.d2_m * c
        dx, dy = jp.d2_m * c, -jp.d2_m * s
        ddx, ddy = -jp.d2_m * s, -jp.d2_m * c
    length = math.sqrt(x * x + y * y)
    dlen = (x * dx + y * dy) / length  # = cross(B_iD_i, RD_i)/|B_iD_i| up to sign
    ddlen = (dx * dx + x * ddx + dy * dy + y * ddy - dlen * dlen) / length
    return length, dlen, ddlen


@kernel(inline="always")
def muscle_geometry_sc(
    sin_theta: float, cos_theta: float, jp: JointParams, muscle: int
) -> tuple[float, float, float, float, float]:
    length, dlen, ddlen = _rod(sin_theta, cos_theta, jp, muscle)
    length_c = jp.length_c1_m if muscle == 1 else jp.length_c2_m
    # (2.11) with the printed "+" corrected: contraction falls as the rod lengthens.
    eps = jp.eps_c_pct + (length_c - length) / jp.l0_m * 100.0
    deps = -dlen / jp.l0_m * 100.0
    # r_i >= 0; its sign follows dlen so that d r/d theta is consistent.
    sign = 1.0 if dlen >= 0.0 else -1.0
    r = sign * dlen
    dr = sign * ddlen
    l02 = jp.l0_m * jp.l0_m
    f = force_function(eps)
    t = jp.force_scale * l02 * f * r  # (2.4)-(2.5)
    dt = jp.force_scale * l02 * (force_function_slope(eps) * deps * r + f * dr)
    l03_m3 = jp.volume_scale * jp.l0_m * jp.l0_m * jp.l0_m * 1e-6  # ml -> m^3
    vol = l03_m3 * volume_function(eps) + jp.dead_volume_m3
    dvol = l03_m3 * volume_function_slope(eps) * deps
    return eps, t, dt, vol, dvol


@kernel(inline="always")
def muscle_geometry(theta: float, jp: JointParams, muscle: int) -> tuple[float, float, float, float, float]:
    """(eps %, t Nm/bar, dt/dtheta, V m^3, dV/dtheta) of muscle 1 or 2 at joint angle theta."""
    return muscle_geometry_sc(math.sin(theta), math.cos(theta), jp, muscle)


def attachment_points_m(theta_rad: float, jp: JointParams) -> tuple[tuple[float, float], ...]:
    """(B1, D1, B2, D2) as (x, y) relative to the pivot R, y up (2.6-2.9): for drawing the joint."""
    s, c = math.sin(theta_rad), math.cos(theta_rad)
    sin1 = jp.sin_alpha1 * c - jp.cos_alpha1 * s  # sin(alpha1 - theta)
    cos1 = jp.cos_alpha1 * c + jp.sin_alpha1 * s
    sin2 = jp.sin_alpha2 * c + jp.cos_alpha2 * s  # sin(alpha2 + theta)
    cos2 = jp.cos_alpha2 * c - jp.sin_alpha2 * s
    return (
        (-jp.b1_m, -jp.lb_m), (-jp.d1_m * sin1, jp.d1_m * cos1),
        (jp.b2_m, -jp.lb_m), (jp.d2_m * sin2, jp.d2_m * cos2),
    )


def central_rod_length_m(b_m: float, lb_m: float, d_m: float, alpha_rad: float) -> float:
    return math.hypot(b_m - d_m * math.sin(alpha_rad), lb_m + d_m * math.cos(alpha_rad))


@kernel()
def closed_muscle_pressure_bar(
    p0_bar: float, v0_m3: float, v_m3: float, n: float, p_atm_bar: float
) -> float:
    """Gauge pressure of a closed muscle after a volume change: P V^n = P0 V0^n (2.13)."""
    return (p_atm_bar + p0_bar) * (v0_m3 / v_m3) ** n - p_atm_bar


@kernel()
def closed_joint_stiffness(
    theta: float, jp: JointParams, n: float, p_atm_bar: float,
    p1_0_bar: float, p2_0_bar: float, v1_0_m3: float, v2_0_m3: float,
) -> float:
    """K = dT/dtheta with both muscles closed (2.12 with 2.15; equals 2.16), Nm/rad."""
    _, t1, dt1, v1, dv1 = muscle_geometry(theta, jp, 1)
    _, t2, dt2, v2, dv2 = muscle_geometry(theta, jp, 2)
    p1 = closed_muscle_pressure_bar(p1_0_bar, v1_0_m3, v1, n, p_atm_bar)
    p2 = closed_muscle_pressure_bar(p2_0_bar, v2_0_m3, v2, n, p_atm_bar)
    dp1 = -n * (p_atm_bar + p1_0_bar) * v1_0_m3**n / v1 ** (n + 1.0) * dv1  # (2.15)
    dp2 = -n * (p_atm_bar + p2_0_bar) * v2_0_m3**n / v2 ** (n + 1.0) * dv2
    return dp1 * t1 + p1 * dt1 - dp2 * t2 - p2 * dt2
