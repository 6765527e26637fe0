"""The joint controller of Figure 3.1: computed torque -> delta-p unit (+ p_s) -> bang-bang.

One implementation: `controller_step` is a compiled function over explicit parameters and
state. `Controller` wraps it for the real-time loop (simulated rig or card); the offline
simulator calls the very same function inside its compiled loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ppam_core.bangbang import BangBangLevels, bangbang_update
from ppam_core.computed_torque import (
    delta_p_bar,
    desired_pressures_bar,
    required_torque_nm,
    servo_acceleration,
)
from ppam_core.jit import kernel
from ppam_core.joint import JointParams, muscle_geometry
from ppam_core.signals import N_SIGNALS, write_valve_counts
from ppam_core.stiffness import required_stiffness, slope_matched_ps
from ppam_core.trajectory import TrajectoryParams, desired, in_motion
from ppam_core.velocity_filter import FilterCoefficients, filter_step

PS_CONSTANT, PS_CALCULATED, PS_ONLINE = 0, 1, 2
PS_MODES = {"constant": PS_CONSTANT, "calculated": PS_CALCULATED, "online": PS_ONLINE}


class ControllerParams(NamedTuple):
    kp: float
    kd: float
    ki: float
    sample_time_s: float
    ps_mode: int
    ps_nm: float  # the constant, or the calculated value of (3.13)
    ps_min_nm: float
    ps_max_nm: float
    approach_ps_nm: float
    p_max_bar: float
    ideal_velocity: bool
    velocity_filter: FilterCoefficients
    levels: BangBangLevels
    inertia_hat: float
    gravity_moment_hat: float
    joint_hat: JointParams
    n: float
    p_atm_bar: float
    release_s: float
    trajectory: TrajectoryParams
    ps_online_scale: float = 1.0  # 1 + deviation.ps: a deliberate error on the online p_s (Figure 4.14)
    release_vent: bool = False  # after release_s: exhausts open (vented) instead of every valve closed


# Controller state layout
S_INTEGRAL, S_THETA_PREV, S_RAW_PREV, S_VEL_PREV, S_IN1, S_EX1, S_IN2, S_EX2, S_STARTED = range(9)
STATE_SIZE = 9
# Output layout
O_THETA_DES, O_OMEGA_DES, O_P1_DES, O_P2_DES, O_PS, O_TORQUE_DES, O_OMEGA_USED = range(7)
OUT_SIZE = 7


@kernel()
def stiffness_parameter_nm(cp: ControllerParams, t: float, theta: float, torque: float) -> float:
    if not in_motion(cp.trajectory, t):
        return cp.approach_ps_nm
    if cp.ps_mode != PS_ONLINE:
        return cp.ps_nm
    theta_d, _, _, omega = desired(cp.trajectory, t)
    k = required_stiffness(cp.inertia_hat, cp.gravity_moment_hat, omega, theta_d)
    ps1, ps2 = slope_matched_ps(cp.joint_hat, cp.n, cp.p_atm_bar, theta, torque, k)
    return min(max(cp.ps_online_scale * 0.5 * (ps1 + ps2), cp.ps_min_nm), cp.ps_max_nm)


@kernel()
def controller_step(
    cp: ControllerParams, cs, t: float, theta: float, omega: float,
    p1_abs_bar: float, p2_abs_bar: float, out, signals,
) -> None:
    """One controller sample: measured angle (and true velocity if ideal) and absolute pressures in,
    desired quantities in `out` and the 8 valve signals in `signals`."""
    ts = cp.sample_time_s
    theta_d, omega_d, accel_d, _ = desired(cp.trajectory, t)
    if cp.ideal_velocity:
        vel = omega
    else:
        raw = (theta - cs[S_THETA_PREV]) / ts if cs[S_STARTED] > 0.0 else 0.0
        vel = filter_step(cp.velocity_filter, raw, cs[S_RAW_PREV], cs[S_VEL_PREV])
        cs[S_RAW_PREV] = raw
        cs[S_VEL_PREV] = vel
    cs[S_THETA_PREV] = theta
    cs[S_STARTED] = 1.0
    cs[S_INTEGRAL] += (theta_d - theta) * ts
    u = servo_acceleration(cp.kp, cp.kd, cp.ki, theta_d, omega_d, accel_d, theta, vel, cs[S_INTEGRAL])
    torque = required_torque_nm(cp.inertia_hat, cp.gravity_moment_hat, theta, u)
    _, t1, _, _, _ = muscle_geometry(theta, cp.joint_hat, 1)
    _, t2, _, _, _ = muscle_geometry(theta, cp.joint_hat, 2)
    ps = stiffness_parameter_nm(cp, t, theta, torque)
    p1_d, p2_d = desired_pressures_bar(ps, delta_p_bar(torque, t1, t2), t1, t2, cp.p_max_bar)
    if t >= cp.release_s:  # free oscillation: every valve closed, or the muscles vented
        in1 = in2 = 0
        ex1 = ex2 = 4 if cp.release_vent else 0
    else:
        in1, ex1 = bangbang_update(p1_d - (p1_abs_bar - cp.p_atm_bar), p1_abs_bar, int(cs[S_IN1]), int(cs[S_EX1]), cp.levels)
        in2, ex2 = bangbang_update(p2_d - (p2_abs_bar - cp.p_atm_bar), p2_abs_bar, int(cs[S_IN2]), int(cs[S_EX2]), cp.levels)
    cs[S_IN1], cs[S_EX1], cs[S_IN2], cs[S_EX2] = in1, ex1, in2, ex2
    write_valve_counts(signals, 1, in1, ex1)
    write_valve_counts(signals, 2, in2, ex2)
    out[O_THETA_DES] = theta_d
    out[O_OMEGA_DES] = omega_d
    out[O_P1_DES] = p1_d
    out[O_P2_DES] = p2_d
    out[O_PS] = ps
    out[O_TORQUE_DES] = torque
    out[O_OMEGA_USED] = vel


@kernel()
def holding_pressures_bar(cp: ControllerParams, theta: float) -> tuple[float, float]:
    """Delta-p pressures that hold the pendulum at rest at theta against gravity (SPEC §6)."""
    torque = required_torque_nm(cp.inertia_hat, cp.gravity_moment_hat, theta, 0.0)
    _, t1, _, _, _ = muscle_geometry(theta, cp.joint_hat, 1)
    _, t2, _, _, _ = muscle_geometry(theta, cp.joint_hat, 2)
    ps = stiffness_parameter_nm(cp, 0.0, theta, torque)
    return desired_pressures_bar(ps, delta_p_bar(torque, t1, t2), t1, t2, cp.p_max_bar)


@dataclass(frozen=True)
class ControllerOutput:
    theta_des_rad: float
    omega_des_rad_s: float
    p1_des_bar: float
    p2_des_bar: float
    ps_nm: float
    torque_des_nm: float
    omega_used_rad_s: float
    signals: tuple[int, ...]


class Controller:
    """The controller object with explicit state, stepped once per sample by a real-time loop."""

    def __init__(self, params: ControllerParams):
        self.params = params
        self.state = np.zeros(STATE_SIZE)
        self.out = np.zeros(OUT_SIZE)
        self.signals = np.zeros(N_SIGNALS, dtype=np.int64)
        # the parameters bound once for a compiled tick (ppam_core/tick.py), kept in step by set_gains
        self.binding = None

    def reset(self) -> None:
        self.state[:] = 0.0
        self.signals[:] = 0

    def set_gains(self, kp: float, kd: float, ki: float) -> None:
        """Gains may change during a run (the Control tab); the state is kept."""
        self.params = self.params._replace(kp=kp, kd=kd, ki=ki)
        if self.binding is not None:
            self.binding.set_controller(self.params)

    def step(self, t_s: float, theta_rad: float, omega_rad_s: float, p1_abs_bar: float, p2_abs_bar: float) -> np.ndarray:
        """Run one sample; returns the 8 valve signals (an internal buffer, copy to keep)."""
        controller_step(self.params, self.state, t_s, theta_rad, omega_rad_s, p1_abs_bar, p2_abs_bar, self.out, self.signals)
        return self.signals

    def output(self) -> ControllerOutput:
        o = self.out
        return ControllerOutput(
            float(o[O_THETA_DES]), float(o[O_OMEGA_DES]), float(o[O_P1_DES]), float(o[O_P2_DES]),
            float(o[O_PS]), float(o[O_TORQUE_DES]), float(o[O_OMEGA_USED]), tuple(int(s) for s in self.signals),
        )
