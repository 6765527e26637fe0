"""Valve-level expectations for the rig: pressure slopes (eq 3.17 with ISO 6358 flows), leaks,
closed-muscle invariants and flow estimates from measured pressures. Pure functions, SI units."""

from __future__ import annotations

from ppam_core import plant as pl
from ppam_core.iso6358 import valve_mass_flow_kg_s
from ppam_core.jit import kernel
from ppam_core.joint import JointParams, muscle_geometry
from ppam_core.pneumatics import (
    R_AIR,
    RHO0,
    T_ATM_K,
    PneumaticParams,
    exergy_rates_w,
    exhaust_mass_flow_kg_s,
    inlet_mass_flow_kg_s,
    pressure_rate_pa_s,
)
from ppam_core.signals import open_valve_counts


def expected_pressure_slope_pa_s(
    prm: pl.PlantParams, p_abs_pa: float, volume_m3: float, dvolume_m3_s: float,
    n_inlets: float, n_exhausts: float, t_muscle_k: float = T_ATM_K,
) -> float:
    """dp/dt of one muscle with the given open-valve counts (3.17, flows by 3.18).

    With the valves of one signal open and the volume nearly constant this is the closed-muscle
    filling (or venting) slope n r T m_dot / V that a valve test compares against. The air
    temperature in the muscle is not measured: T_sup (293 K) is the thesis's assumption.
    """
    pneu = prm.pneu
    m_in = inlet_mass_flow_kg_s(pneu, p_abs_pa, n_inlets)
    n_ex = pl.exhausts_through_silencer(n_exhausts, prm)
    m_ex = exhaust_mass_flow_kg_s(pneu, p_abs_pa, t_muscle_k, n_ex)  # < 0 below atmosphere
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
    """Let air pass between each muscle and the atmosphere through an orifice of the given
    ISO 6358 conductance for dt_s, either way (SPEC §5; operator splitting after the plant step).
    Out: the remaining gas expands polytropically in the unchanged volume. In (a muscle below
    the atmosphere): air at T_atm, the pressure rises by (3.17) at constant volume. Neither
    overshoots the atmosphere."""
    for k in range(2):
        c = leak1_c_m3_s_pa if k == 0 else leak2_c_m3_s_pa
        if c <= 0.0:
            continue
        p = y[pl.P1 + k]
        m = y[pl.M1 + k]
        if p == pneu.atm_pa or m <= 0.0:
            continue
        volume = muscle_geometry(y[pl.THETA], jp, k + 1)[3]
        if p > pneu.atm_pa:
            temp_k = p * volume / (m * R_AIR)  # (3.19)
            dm = valve_mass_flow_kg_s(p, temp_k, pneu.atm_pa, c, pneu.valve_b, RHO0) * dt_s
            dm = min(dm, 0.5 * m)
            m_new = m - dm
            y[pl.M1 + k] = m_new
            y[pl.P1 + k] = max(pneu.atm_pa, p * (m_new / m) ** pneu.n)
        else:
            dm = valve_mass_flow_kg_s(pneu.atm_pa, T_ATM_K, p, c, pneu.valve_b, RHO0) * dt_s
            y[pl.M1 + k] = m + dm
            y[pl.P1 + k] = min(pneu.atm_pa, p + pneu.n * R_AIR * T_ATM_K * dm / volume)


@kernel()
def accumulate_estimated_flows(
    prm: pl.PlantParams, p1_abs_pa: float, p2_abs_pa: float, signals, dt_s: float, acc
) -> None:
    """Air and exergy estimated from measured pressures and the valve signals, added to
    acc = (air_in1, air_ex1, air_in2, air_ex2, x_in1, x_ex1, x_in2, x_ex2) over dt_s.

    For a card that measures no flow: the ISO 6358 model at the measured pressure, air
    assumed at 293 K (the same layout as the plant's accumulators)."""
    pneu = prm.pneu
    for k in range(2):
        p = p1_abs_pa if k == 0 else p2_abs_pa
        n_in, n_ex = open_valve_counts(signals, k + 1)
        m_in = inlet_mass_flow_kg_s(pneu, p, n_in)
        m_ex = exhaust_mass_flow_kg_s(pneu, p, T_ATM_K, pl.exhausts_through_silencer(n_ex, prm))
        x_in, x_out = exergy_rates_w(pneu, p, T_ATM_K, m_in, m_ex)
        acc[2 * k] += m_in * dt_s
        # air drawn in (m_ex < 0) is in neither air in nor air out (SPEC §5); this layout has no slot for it
        acc[2 * k + 1] += max(m_ex, 0.0) * dt_s
        acc[4 + 2 * k] += x_in * dt_s
        acc[4 + 2 * k + 1] += x_out * dt_s


def pressure_after_s(
    prm: pl.PlantParams, p_abs_pa: float, volume_m3: float, open_s: float, n_inlets: float, n_exhausts: float,
    step_s: float = 1e-3,
) -> float:
    """Pressure of a muscle at constant volume after its valves were open for open_s (3.17 with
    3.18 flows, explicit Euler at step_s): a valve test is refused before it starts when this
    passes the pressure limit (the slope falls as the muscle fills, so a linear guess overshoots)."""
    p = p_abs_pa
    for _ in range(int(round(open_s / step_s))):
        p += expected_pressure_slope_pa_s(prm, p, volume_m3, 0.0, n_inlets, n_exhausts) * step_s
    return p


@kernel()
def fill_joint_torque_nm(theta_rad, p1_bar, p2_bar, jp: JointParams, out) -> None:
    """out[i] = p1 t1(theta) - p2 t2(theta) (2.5) for arrays of measured angles and gauge pressures
    (vectorised so a real-time loop can fill a whole chunk in one call)."""
    for i in range(theta_rad.shape[0]):
        _, t1, _, _, _ = muscle_geometry(theta_rad[i], jp, 1)
        _, t2, _, _, _ = muscle_geometry(theta_rad[i], jp, 2)
        out[i] = pl.joint_torque_nm(p1_bar[i], p2_bar[i], t1, t2)
