"""Muscle thermodynamics (§3.4.3, eqs 3.17-3.20) and the valve groups of SPEC §5."""

from __future__ import annotations

import math
from typing import NamedTuple

from ppam_core.iso6358 import valve_mass_flow_at_kg_s, valve_mass_flow_kg_s
from ppam_core.jit import kernel

R_AIR = 287.0  # J/(kg K)
RHO0 = 1.185  # kg/m^3, standard conditions of ISO 6358
T_ATM_K = 293.0


class PneumaticParams(NamedTuple):
    n: float
    valve_c_m3_s_pa: float
    valve_b: float
    supply_pa: float
    atm_pa: float
    t_supply_k: float
    # Fixed by the above, evaluated once (pneumatic_params) rather than at every right-hand side:
    supply_temperature_factor: float  # sqrt(T_ref / t_supply) of (3.18)
    log_supply_ratio: float  # ln(supply / atm) of (3.24)


@kernel(inline="always")
def inlet_mass_flow_kg_s(pp: PneumaticParams, p_pa: float, n_inlets: float) -> float:
    """Flow in through the open inlets (3.18): the supply is always upstream of an inlet."""
    if n_inlets <= 0.0:
        return 0.0
    return n_inlets * valve_mass_flow_at_kg_s(pp.supply_pa, pp.supply_temperature_factor, p_pa, pp.valve_c_m3_s_pa,
                                               pp.valve_b, RHO0)


@kernel(inline="always")
def exhaust_mass_flow_kg_s(pp: PneumaticParams, p_pa: float, temp_k: float, n_exhausts: float) -> float:
    """Flow out through the open exhausts (SPEC §5): positive to the atmosphere, negative when
    the muscle is below it and air comes in (the atmosphere upstream, at T_atm)."""
    if n_exhausts <= 0.0:
        return 0.0
    if p_pa >= pp.atm_pa:
        return n_exhausts * valve_mass_flow_kg_s(p_pa, temp_k, pp.atm_pa, pp.valve_c_m3_s_pa, pp.valve_b, RHO0)
    return -n_exhausts * valve_mass_flow_kg_s(pp.atm_pa, T_ATM_K, p_pa, pp.valve_c_m3_s_pa, pp.valve_b, RHO0)


@kernel(inline="always")
def muscle_flows(
    pp: PneumaticParams, p_pa: float, m_kg: float, v_m3: float, n_inlets: float, n_exhausts: float
) -> tuple[float, float, float]:
    """(m_dot_in, m_dot_ex, air temperature) for one muscle with the given open-valve counts;
    m_dot_ex < 0 is air drawn in through an exhaust."""
    temp = p_pa * v_m3 / (m_kg * R_AIR)  # (3.19)
    return inlet_mass_flow_kg_s(pp, p_pa, n_inlets), exhaust_mass_flow_kg_s(pp, p_pa, temp, n_exhausts), temp


@kernel(inline="always")
def pressure_rate_pa_s(
    pp: PneumaticParams, p_pa: float, temp_k: float, v_m3: float, dv_m3_s: float,
    m_in: float, m_ex: float,
) -> float:
    """(3.17): polytropic pressure change from inflow, outflow and volume change. Air leaving
    carries the muscle's temperature; air drawn in through an exhaust (m_ex < 0) T_atm's."""
    t_ex = temp_k if m_ex > 0.0 else T_ATM_K
    return pp.n / v_m3 * (R_AIR * pp.t_supply_k * m_in - R_AIR * t_ex * m_ex - p_pa * dv_m3_s)


@kernel(inline="always")
def supply_exergy_rate_w(pp: PneumaticParams, m_in: float) -> float:
    """Isothermal exergy of the air taken from the supply (3.24)."""
    return m_in * R_AIR * T_ATM_K * pp.log_supply_ratio if m_in > 0.0 else 0.0


@kernel(inline="always")
def vent_factors(pp: PneumaticParams, p_pa: float, temp_k: float, m_ex: float) -> tuple[float, float]:
    """(m_ex R T, p / p_atm): the vented exergy rate of (3.25) is `vented_exergy_rate_w` of them.
    Apart, so that the lockstep lanes take the logarithm only where air leaves (ppam_core/lockstep.py)."""
    return m_ex * R_AIR * temp_k, p_pa / pp.atm_pa


@kernel(inline="always")
def vented_exergy_rate_w(flow_factor: float, pressure_ratio: float) -> float:
    """Isothermal exergy of the air vented (3.25); air drawn in from the atmosphere (m_ex < 0)
    carries none (SPEC §5)."""
    return flow_factor * math.log(pressure_ratio) if flow_factor > 0.0 else 0.0


@kernel(inline="always")
def exergy_rates_w(pp: PneumaticParams, p_pa: float, temp_k: float, m_in: float, m_ex: float) -> tuple[float, float]:
    """Isothermal exergy of the air taken from the supply and of the air vented (3.24-3.25)."""
    flow_factor, pressure_ratio = vent_factors(pp, p_pa, temp_k, m_ex)
    return supply_exergy_rate_w(pp, m_in), vented_exergy_rate_w(flow_factor, pressure_ratio)


def ideal_gas_mass_kg(p_pa: float, v_m3: float, temp_k: float = T_ATM_K) -> float:
    """Air mass from the perfect gas law (3.19 solved for m), 293 K unless told."""
    return p_pa * v_m3 / (R_AIR * temp_k)
