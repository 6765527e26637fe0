"""The pendulum plant: joint mechanics + muscle pneumatics, fixed-step RK4 at 50 us (§3.4.4)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ppam_core.iso6358 import through_series_conductance
from ppam_core.jit import kernel
from ppam_core.joint import JointParams, muscle_geometry, muscle_geometry_sc
from ppam_core.pneumatics import (
    PneumaticParams,
    ideal_gas_mass_kg,
    muscle_flows,
    pressure_rate_pa_s,
    supply_exergy_rate_w,
    vent_factors,
    vented_exergy_rate_w,
)
from ppam_core.sensors import PressureSensorParams
from ppam_core.signals import N_SIGNALS, conductance_weighted_counts

# State vector layout
THETA, OMEGA, P1, P2, M1, M2 = 0, 1, 2, 3, 4, 5
AIR_IN1, AIR_EX1, AIR_IN2, AIR_EX2 = 6, 7, 8, 9  # accumulated kg
EXERGY_IN1, EXERGY_EX1, EXERGY_IN2, EXERGY_EX2 = 10, 11, 12, 13  # accumulated J
AIR_DRAWN1, AIR_DRAWN2 = 14, 15  # accumulated kg drawn in from the atmosphere through an exhaust
STATE_SIZE = 16


class PlantParams(NamedTuple):
    joint: JointParams
    pneu: PneumaticParams
    inertia_kgm2: float
    gravity_moment_nm: float
    friction_nms: float
    valve_c_scale: tuple[float, ...] = (1.0,) * N_SIGNALS  # per valve signal: conductance / nominal C
    # A leak per muscle as an always-open orifice to the atmosphere, in nominal exhaust valves
    # (leak C / valve C): the same ISO 6358 flow, both ways (SPEC §5), counted as air out.
    leak_valves: tuple[float, float] = (0.0, 0.0)
    # Outlet valves per muscle over the signals' 4 (model.pneumatics.exhaust_valves_per_muscle / 4)
    exhaust_valve_scale: float = 1.0
    # valve C over the exhaust silencer's C (model.pneumatics.exhaust_silencer_c); 0 = no silencer
    valve_over_silencer_c: float = 0.0
    # the pressure readings of non-ideal sensors (offline simulation)
    sensors: PressureSensorParams = PressureSensorParams()


@kernel(inline="always")
def joint_torque_nm(p1_bar: float, p2_bar: float, t1: float, t2: float) -> float:
    """(2.5): restoring muscle torque."""
    return p1_bar * t1 - p2_bar * t2


@kernel(inline="always")
def exhausts_through_silencer(n_exhaust_valves: float, prm: PlantParams) -> float:
    """Open exhaust valves (in nominal valves, 2 per exhaust signal) as the muscle's outlet: its
    exhaust_valve_scale x as many valves, through its silencer (iso6358.through_series_conductance)."""
    return through_series_conductance(n_exhaust_valves * prm.exhaust_valve_scale, prm.valve_over_silencer_c)


@kernel(inline="always")
def valve_counts(signals, prm: PlantParams) -> tuple[float, float, float, float]:
    """(inlets of muscle 1, its exhausts, inlets of muscle 2, its exhausts) in nominal valves: the
    open outlet valves (each exhaust signal driving exhaust_valve_scale x 2 of them) through the
    muscle's silencer, then each leak (an orifice of its own, past the silencer) counted as
    exhausts: all the right-hand side takes from the signals. They change only when the valves
    switch, so `advance` evaluates them once per command, not per stage."""
    n_in1, n_ex1 = conductance_weighted_counts(signals, prm.valve_c_scale, 1)
    n_in2, n_ex2 = conductance_weighted_counts(signals, prm.valve_c_scale, 2)
    n_ex1 = exhausts_through_silencer(n_ex1, prm)
    n_ex2 = exhausts_through_silencer(n_ex2, prm)
    return n_in1, n_ex1 + prm.leak_valves[0], n_in2, n_ex2 + prm.leak_valves[1]


@kernel(inline="always")
def _muscle_rates(
    p: float, m: float, v: float, dv_m3_s: float, n_in: float, n_ex: float, pneu: PneumaticParams
) -> tuple[float, float, float, float, float, float, float, float]:
    """(dp/dt, dm/dt, air in, air out, air drawn, exergy in, and the vent's two `vent_factors`) of
    one muscle."""
    m_in, m_ex, temp = muscle_flows(pneu, p, m, v, n_in, n_ex)
    flow_factor, pressure_ratio = vent_factors(pneu, p, temp, m_ex)
    return (
        pressure_rate_pa_s(pneu, p, temp, v, dv_m3_s, m_in, m_ex),
        m_in - m_ex,  # (3.20)
        m_in,
        max(m_ex, 0.0),
        max(-m_ex, 0.0),  # neither air in nor air out (SPEC §5)
        supply_exergy_rate_w(pneu, m_in),
        flow_factor,
        pressure_ratio,
    )


@kernel(inline="always")
def rates_but_vented_exergy(
    x: tuple[float, ...], sin_t: float, cos_t: float, counts: tuple[float, float, float, float], prm: PlantParams
) -> tuple[tuple[float, ...], tuple[float, float, float, float]]:
    """`_rates` with 0 for the vented exergy (EXERGY_EX1, EXERGY_EX2), and both muscles'
    `vent_factors` (the lockstep lanes evaluate those apart)."""
    _, omega, p1, p2, m1, m2 = x
    atm = prm.pneu.atm_pa
    _, t1, _, v1, dv1 = muscle_geometry_sc(sin_t, cos_t, prm.joint, 1)
    _, t2, _, v2, dv2 = muscle_geometry_sc(sin_t, cos_t, prm.joint, 2)
    torque = joint_torque_nm((p1 - atm) * 1e-5, (p2 - atm) * 1e-5, t1, t2)
    # SPEC §1: D theta'' = -T - M_g sin(theta) - c_f theta'
    domega = (-torque - prm.gravity_moment_nm * sin_t - prm.friction_nms * omega) / prm.inertia_kgm2
    n_in1, n_ex1, n_in2, n_ex2 = counts
    dp1, dm1, in1, ex1, drawn1, x_in1, f1, r1 = _muscle_rates(p1, m1, v1, dv1 * omega, n_in1, n_ex1, prm.pneu)
    dp2, dm2, in2, ex2, drawn2, x_in2, f2, r2 = _muscle_rates(p2, m2, v2, dv2 * omega, n_in2, n_ex2, prm.pneu)
    return ((omega, domega, dp1, dp2, dm1, dm2, in1, ex1, in2, ex2, x_in1, 0.0, x_in2, 0.0, drawn1, drawn2),
            (f1, r1, f2, r2))


# Inlined, and RK4 evaluates it from one place (its stage loop). As a called function, each stage
# passed the whole PlantParams by value (~45 floats through the stack): a simulation took ~19 %
# longer. Four inlined copies (one per stage) took ~22 s more to compile from cold, the loop ~1 s.
@kernel(inline="always")
def _rates(
    x: tuple[float, ...], sin_t: float, cos_t: float, counts: tuple[float, float, float, float], prm: PlantParams
) -> tuple[float, ...]:
    """The right-hand side at the fed-back state x = (theta, omega, p1, p2, m1, m2), with sin and
    cos of its theta, and the valves of `valve_counts`: dy/dt in the state's layout (THETA ...
    AIR_DRAWN2). Values, not stores to an array: RK4 then sums its stages without work arrays."""
    d, (f1, r1, f2, r2) = rates_but_vented_exergy(x, sin_t, cos_t, counts, prm)
    return (d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8], d[9], d[10], vented_exergy_rate_w(f1, r1),
            d[12], vented_exergy_rate_w(f2, r2), d[14], d[15])


@kernel(inline="always")
def _fed_back(y) -> tuple[float, float, float, float, float, float]:
    return y[THETA], y[OMEGA], y[P1], y[P2], y[M1], y[M2]


@kernel()
def plant_rhs(y, signals, prm: PlantParams, dy) -> None:
    """The right-hand side (_rates) as a whole state derivative into `dy`, for an integrator that
    takes one (tests/test_invariants.py checks RK4 against scipy's DOP853 with it)."""
    rates = _rates(_fed_back(y), math.sin(y[THETA]), math.cos(y[THETA]), valve_counts(signals, prm), prm)
    for i in range(STATE_SIZE):
        dy[i] = rates[i]


@kernel(inline="always")
def _stage(x: tuple[float, ...], h: float, d: tuple[float, ...]) -> tuple[float, float, float, float, float, float]:
    """x + h d over the fed-back entries: the state at which the next RK4 stage evaluates the
    right-hand side."""
    return x[0] + h * d[0], x[1] + h * d[1], x[2] + h * d[2], x[3] + h * d[3], x[4] + h * d[4], x[5] + h * d[5]


@kernel(inline="always")
def _plus_scaled(s: tuple[float, ...], w: float, d: tuple[float, ...]) -> tuple[float, ...]:
    """s + w d over the whole state: RK4's weighted sum of its stages."""
    return (s[0] + w * d[0], s[1] + w * d[1], s[2] + w * d[2], s[3] + w * d[3], s[4] + w * d[4], s[5] + w * d[5],
            s[6] + w * d[6], s[7] + w * d[7], s[8] + w * d[8], s[9] + w * d[9], s[10] + w * d[10],
            s[11] + w * d[11], s[12] + w * d[12], s[13] + w * d[13], s[14] + w * d[14], s[15] + w * d[15])


_NO_RATES = (0.0,) * STATE_SIZE
ROTATION_SERIES_MAX_RAD = 0.01  # |delta| up to which `sin_cos_after` sums its series


@kernel(inline="always")
def sin_cos_after(a_rad: float, sin_a: float, cos_a: float, delta_rad: float) -> tuple[float, float]:
    """sin and cos of a + delta from those of a, by the angle-addition formulas with the Taylor
    series of sin(delta) to delta^5 and cos(delta) to delta^6: for |delta| <= 0.01 the first term
    left out is below 3e-18, under an ulp of the result. An RK4 stage moves theta by
    h * omega, ~1e-3 rad at most, and libm's sincos was a fifth of a simulation's time; a larger
    delta takes the library's functions."""
    if abs(delta_rad) > ROTATION_SERIES_MAX_RAD:
        return math.sin(a_rad + delta_rad), math.cos(a_rad + delta_rad)
    return rotated_by_series(sin_a, cos_a, delta_rad)


@kernel(inline="always")
def rotated_by_series(sin_a: float, cos_a: float, delta_rad: float) -> tuple[float, float]:
    """`sin_cos_after`'s series, for |delta| <= ROTATION_SERIES_MAX_RAD (the caller checks)."""
    d2 = delta_rad * delta_rad
    sin_d = delta_rad * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0))
    cos_d = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0))
    return sin_a * cos_d + cos_a * sin_d, cos_a * cos_d - sin_a * sin_d


@kernel(inline="always")
def rk4_stage(stage: int, dt_s: float) -> tuple[float, float]:
    """(offset in time, weight) of RK4 stage 0..3: 0, dt/2, dt/2, dt weighted 1, 2, 2, 1."""
    h = 0.0 if stage == 0 else (dt_s if stage == 3 else 0.5 * dt_s)
    return h, (1.0 if stage == 0 or stage == 3 else 2.0)


@kernel(inline="always")
def rk4_step(y, sin_0: float, cos_0: float, counts, prm: PlantParams, dt_s: float) -> tuple[float, float]:
    """One classical RK4 step (§3.4.4) with the valves of `valve_counts`: stages at 0, dt/2,
    dt/2, dt weighted 1, 2, 2, 1. The stage states need only the entries the right-hand side
    reads (theta, omega, p, m); the accumulators behind them are integrated, never fed back.
    Takes sin and cos of y's theta and returns those of the new theta, so that a run of steps
    calls sincos once (`advance` starts each run from the library's values: the rotations'
    rounding, an ulp each, cannot build up over more than one controller period)."""
    x = _fed_back(y)
    d = _NO_RATES
    total = _NO_RATES
    for stage in range(4):
        h, weight = rk4_stage(stage, dt_s)
        xs = x if stage == 0 else _stage(x, h, d)
        sin_t, cos_t = (sin_0, cos_0) if stage == 0 else sin_cos_after(x[0], sin_0, cos_0, h * d[0])
        d = _rates(xs, sin_t, cos_t, counts, prm)
        total = d if stage == 0 else _plus_scaled(total, weight, d)
    for i in range(STATE_SIZE):
        y[i] += dt_s / 6.0 * total[i]
    return sin_cos_after(x[0], sin_0, cos_0, dt_s / 6.0 * total[0])


@kernel(inline="always")
def _issue(active, pending) -> None:
    """Copy the pending command into `active` as a loop: a slice assignment brings numba's
    shape-mismatch error, whose message formatting took ~3 s of every cold compile."""
    for i in range(N_SIGNALS):
        active[i] = pending[i]


@kernel()
def advance(y, active, pending, delay_steps: int, n_steps: int, dt_s: float, prm: PlantParams) -> None:
    """Integrate n_steps; the valves follow `active` for delay_steps, then `pending` (SPEC §5 delay).

    On return `active` holds `pending`: the command now in effect.
    """
    counts = valve_counts(active, prm)
    sin_t, cos_t = math.sin(y[THETA]), math.cos(y[THETA])
    for step in range(n_steps):
        if step == delay_steps:
            _issue(active, pending)
            counts = valve_counts(active, prm)
        sin_t, cos_t = rk4_step(y, sin_t, cos_t, counts, prm, dt_s)
    if delay_steps >= n_steps:
        _issue(active, pending)


def initial_state(prm: PlantParams, theta_rad: float, p1_bar: float, p2_bar: float) -> np.ndarray:
    """At rest at theta with the given gauge pressures; air masses from the ideal gas law at 293 K."""
    y = np.zeros(STATE_SIZE)
    y[THETA] = theta_rad
    atm = prm.pneu.atm_pa
    for k in range(2):
        volume = muscle_geometry(theta_rad, prm.joint, k + 1)[3]
        pressure = atm + (p1_bar if k == 0 else p2_bar) * 1e5
        y[P1 + k] = pressure
        y[M1 + k] = ideal_gas_mass_kg(pressure, volume)
    return y


class Plant:
    """The plant with its state, driven by the 8 valve signals; used by SimRig and tests."""

    def __init__(self, prm: PlantParams, y0: np.ndarray, step_s: float, valve_delay_s: float):
        self.prm = prm
        self.y = y0.astype(np.float64).copy()
        self.step_s = step_s
        self.delay_steps = int(round(valve_delay_s / step_s))
        self.active = np.zeros(N_SIGNALS, dtype=np.int64)
        self.t_s = 0.0

    def advance(self, signals: np.ndarray, duration_s: float) -> None:
        """Issue `signals` now and integrate for duration_s (they take effect after the delay)."""
        n_steps = int(round(duration_s / self.step_s))
        pending = np.asarray(signals, dtype=np.int64)
        advance(self.y, self.active, pending, self.delay_steps, n_steps, self.step_s, self.prm)
        self.t_s += n_steps * self.step_s
