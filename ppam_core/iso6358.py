"""Valve mass flow in the ISO 6358 form (3.18) with a laminar blend near equal pressures."""

import math

from ppam_core.jit import kernel

T_REF_K = 293.0
LAMINAR_RATIO = 0.999  # above this pressure ratio the flow is linear in (1 - ratio), SPEC §5


@kernel(inline="always")
def _subsonic_factor(ratio: float, b: float) -> float:
    q = (ratio - b) / (1.0 - b)
    return math.sqrt(max(0.0, 1.0 - q * q))


@kernel()
def valve_mass_flow_kg_s(
    p_up_pa: float, t_up_k: float, p_down_pa: float, c_m3_s_pa: float, b: float, rho0_kg_m3: float
) -> float:
    """Mass flow through one valve from upstream to downstream (3.18a/b); 0 when p_up <= p_down."""
    return valve_mass_flow_at_kg_s(p_up_pa, temperature_factor(t_up_k), p_down_pa, c_m3_s_pa, b, rho0_kg_m3)


@kernel(inline="always")
def temperature_factor(t_up_k: float) -> float:
    """sqrt(T_ref / T_up) of (3.18), apart so that a fixed upstream temperature (the supply's)
    is evaluated once, not at every right-hand side."""
    return math.sqrt(T_REF_K / t_up_k)


@kernel()
def valve_mass_flow_at_kg_s(
    p_up_pa: float, temperature_factor: float, p_down_pa: float, c_m3_s_pa: float, b: float, rho0_kg_m3: float
) -> float:
    """`valve_mass_flow_kg_s` with its `temperature_factor` given."""
    if p_up_pa <= p_down_pa:
        return 0.0
    choked = c_m3_s_pa * p_up_pa * rho0_kg_m3 * temperature_factor
    ratio = p_down_pa / p_up_pa
    if ratio < b:
        return choked
    if ratio <= LAMINAR_RATIO:
        return choked * _subsonic_factor(ratio, b)
    # The subsonic law has an infinite slope at ratio -> 1; a linear blend keeps RK4 stable.
    return choked * _subsonic_factor(LAMINAR_RATIO, b) * (1.0 - ratio) / (1.0 - LAMINAR_RATIO)


@kernel(inline="always")
def through_series_conductance(n_valves: float, valve_over_series_c: float) -> float:
    """n parallel valves of conductance C (n C, the flow of (3.18) being linear in C) in series
    with one element of conductance C_s, in valves of C: n / sqrt(1 + (n C / C_s)^2), from
    1/C_total^2 = 1/(n C)^2 + 1/C_s^2. An approximation (exact for choked restrictions whose
    flow is quadratic in their pressure drop); the combination keeps the valves' b.
    `valve_over_series_c` = C / C_s; 0 = no series element."""
    if valve_over_series_c <= 0.0:
        return n_valves
    r = n_valves * valve_over_series_c
    return n_valves / math.sqrt(1.0 + r * r)


def std_l_min_bar_to_m3_s_pa(c_std_l_min_bar: float) -> float:
    return c_std_l_min_bar * 1e-3 / 60.0 / 1e5
