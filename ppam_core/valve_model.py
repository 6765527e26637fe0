"""Valve-level expectations for the rig: pressure slopes (eq 3.17 with ISO 6358 flows), leaks,
closed-muscle invariants and flow estimates from measured pressures. Pure functions, SI units."""

from __future__ import annotations

import math

from ppam_core import plant as pl
from ppam_core.iso6358 import valve_mass_flow_kg_s
from ppam_core.jit import kernel
from ppam_core.joint import JointParams, muscle_geometry
from ppam_core.pneumatics import R_AIR, RHO0, T_ATM_K, PneumaticParams, exergy_rates_w, pressure_rate_pa_s
from ppam_core.signals import open_valve_counts


def expected_pressure_slope_pa_s(
    pneu: PneumaticParams, p_abs_pa: float, volume_m3: float, dvolume_m3_s: float,
    n_inlets: float, n_exhausts: float, t_muscle_k: float = T_ATM_K,
) -> float:
    """dp/dt of one muscle with the given open-valve counts (3.17, flows by 3.18).

    With the valves of one signal open and the volume nearly constant this is the closed-muscle
    filling (or venting) slope n r T m_dot / V that a valve test compares against. The air
    temperature in the muscle is not measured: T_sup (293 K) is the thesis's assumption.
    """
    m_in = n_inlets * valve_mass_flow_kg_s(
        pneu.supply_pa, pneu.t_supply_k, p_abs_pa, pneu.valve_c_m3_s_pa, pneu.valve_b, RHO0
    )
    m_ex = n_exhausts * valve_mass_flow_kg_s(
        p_abs_pa, t_muscle_k, pneu.atm_pa, pneu.valve_c_m3_s_pa, pneu.valve_b, RHO0
    )
    return float(pressure_rate_pa_s(pneu, p_abs_pa, t_muscle_k, volume_m3, dvolume_m3_s, m_in, m_ex))


def muscle_volume_m3(theta_rad: float, jp: JointParams, muscle: int) -> tuple[float, float]:
    """(V, dV/dtheta) of muscle 1 or 2 at the joint angle."""
    geo = muscle_geometry(theta_rad, jp, muscle)
    return float(geo[3]), float(geo[4])


def closed_muscle_invariant_pa(p_abs_pa: float, volume_m3: float, reference_volume_m3: float, n: float) -> float:
    """P (V/V_ref)^n: constant for a closed, leak-free muscle whatever the joint does (2.12).

    A leak test tracks it instead of the raw pressure, so the pendulum's swinging (which moves
    the volume) does not read as a leak."""
    return p_abs_pa * (volume_m3 / reference_volume_m3) ** n


@kernel()
def apply_leak(
    y, pneu: PneumaticParams, jp: JointParams, leak1_c_m3_s_pa: float, leak2_c_m3_s_pa: float, dt_s: float
) -> None:
    """Let each muscle's air escape to atmosphere through an orifice of the given ISO 6358
    conductance for dt_s (operator splitting after the plant step; the remaining gas expands
    polytropically in the unchanged volume)."""
    for k in range(2):
        c = leak1_c_m3_s_pa if k == 0 else leak2_c_m3_s_pa
        if c <= 0.0:
            continue
        p = y[pl.P1 + k]
        m = y[pl.M1 + k]
        if p <= pneu.atm_pa or m <= 0.0:
            continue
        volume = muscle_geometry(y[pl.THETA], jp, k + 1)[3]
        temp_k = p * volume / (m * R_AIR)  # (3.19)
        dm = valve_mass_flow_kg_s(p, temp_k, pneu.atm_pa, c, pneu.valve_b, RHO0) * dt_s
        dm = min(dm, 0.5 * m)
        m_new = m - dm
        y[pl.M1 + k] = m_new
        y[pl.P1 + k] = max(pneu.atm_pa, p * (m_new / m) ** pneu.n)


@kernel()
def accumulate_estimated_flows(
    pneu: PneumaticParams, p1_abs_pa: float, p2_abs_pa: float, signals, dt_s: float, acc
) -> None:
    """Air and exergy estimated from measured pressures and the valve signals, added to
    acc = (air_in1, air_ex1, air_in2, air_ex2, x_in1, x_ex1, x_in2, x_ex2) over dt_s.

    For a card that measures no flow: the ISO 6358 model at the measured pressure, air
    assumed at 293 K (the same layout as the plant's accumulators)."""
    for k in range(2):
        p = p1_abs_pa if k == 0 else p2_abs_pa
        n_in, n_ex = open_valve_counts(signals, k + 1)
        m_in = 0.0
        m_ex = 0.0
        if n_in > 0.0:
            m_in = n_in * valve_mass_flow_kg_s(pneu.supply_pa, pneu.t_supply_k, p, pneu.valve_c_m3_s_pa, pneu.valve_b, RHO0)
        if n_ex > 0.0:
            m_ex = n_ex * valve_mass_flow_kg_s(p, T_ATM_K, pneu.atm_pa, pneu.valve_c_m3_s_pa, pneu.valve_b, RHO0)
        x_in, x_out = exergy_rates_w(pneu, max(p, pneu.atm_pa), T_ATM_K, m_in, m_ex)
        acc[2 * k] += m_in * dt_s
        acc[2 * k + 1] += m_ex * dt_s
        acc[4 + 2 * k] += x_in * dt_s
        acc[4 + 2 * k + 1] += x_out * dt_s


def pressure_after_s(p_abs_pa: float, slope_pa_s: float, duration_s: float) -> float:
    """Linear extrapolation used to refuse a valve test that would pass the pressure limit."""
    return p_abs_pa + slope_pa_s * duration_s if math.isfinite(slope_pa_s) else math.inf


@kernel()
def fill_joint_torque_nm(theta_rad, p1_bar, p2_bar, jp: JointParams, out) -> None:
    """out[i] = p1 t1(theta) - p2 t2(theta) (2.5) for arrays of measured angles and gauge pressures
    (vectorised so a real-time loop can fill a whole chunk in one call)."""
    for i in range(theta_rad.shape[0]):
        _, t1, _, _, _ = muscle_geometry(theta_rad[i], jp, 1)
        _, t2, _, _, _ = muscle_geometry(theta_rad[i], jp, 2)
        out[i] = pl.joint_torque_nm(p1_bar[i], p2_bar[i], t1, t2)
