"""Valve flow (3.18): continuous, monotonic in the pressure ratio, zero at equal pressures."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from ppam_core.iso6358 import LAMINAR_RATIO, std_l_min_bar_to_m3_s_pa, valve_mass_flow_kg_s

C = std_l_min_bar_to_m3_s_pa(25.0)
B = 0.30
RHO0 = 1.185

pressures = st.floats(min_value=0.5e5, max_value=10e5)
ratios = st.floats(min_value=0.0, max_value=1.0)
temps = st.floats(min_value=200.0, max_value=400.0)


def flow(p_up, ratio, t=293.0, b=B):
    return valve_mass_flow_kg_s(p_up, t, p_up * ratio, C, b, RHO0)


def test_conductance_default_is_4_17e_9():
    assert C == __import__("pytest").approx(4.1667e-9, rel=1e-4)


@given(p_up=pressures, t=temps)
def test_zero_at_equal_pressures(p_up, t):
    assert valve_mass_flow_kg_s(p_up, t, p_up, C, B, RHO0) == 0.0


@given(p_up=pressures, ratio=st.floats(min_value=1.0, max_value=3.0))
def test_no_flow_against_the_pressure(p_up, ratio):
    assert flow(p_up, ratio) == 0.0


@given(p_up=pressures, r1=ratios, r2=ratios, b=st.floats(min_value=0.1, max_value=0.5))
def test_monotonic_non_increasing_in_the_pressure_ratio(p_up, r1, r2, b):
    lo, hi = min(r1, r2), max(r1, r2)
    assert flow(p_up, lo, b=b) >= flow(p_up, hi, b=b)


@settings(max_examples=300)
@given(p_up=pressures, ratio=ratios, b=st.floats(min_value=0.1, max_value=0.5))
def test_continuous_everywhere(p_up, ratio, b):
    # Lipschitz-like bound away from the blend: a tiny change in ratio gives a tiny change in flow
    h = 1e-9
    a, c = flow(p_up, max(0.0, ratio - h), b=b), flow(p_up, min(1.0, ratio + h), b=b)
    choked = C * p_up * RHO0
    assert abs(a - c) <= choked * 1e-3


def test_continuous_at_the_choking_ratio_and_the_laminar_blend():
    p = 5e5
    for point in (B, LAMINAR_RATIO):
        assert math.isclose(flow(p, point - 1e-12), flow(p, point + 1e-12), rel_tol=1e-6, abs_tol=1e-15)


def test_choked_flow_is_independent_of_the_downstream_pressure():
    assert flow(7e5, 0.1) == flow(7e5, 0.29) == C * 7e5 * RHO0
