"""The exhaust silencer and the thesis's remedies in `ppam study rig-experiments` (L742-747,
L1446-1457): Figure 4.17's experiment, 1.75 Hz at p_s 14 Nm after the approach at 30 Nm."""

from __future__ import annotations

import pytest

from ppam_core.config import load_config
from ppam_core.studies.rig_experiments import rig_conditions, sensor_noise_cases, silencer_cases


@pytest.fixture(scope="module")
def cases():
    rig = rig_conditions(load_config(), 300.0, 10.0)
    found = silencer_cases(rig, silencer_c=(None, 50.0), outlet_valves=(4, 8))
    return {(c.silencer_c, c.outlet_valves, c.approach_ps_nm): c for c in found}


def test_the_silencer_slows_the_first_periods_deflation_and_spoils_its_tracking(cases):
    free, silenced = cases[(None, 4, 30.0)], cases[(50.0, 4, 30.0)]
    assert silenced.full_exhaust_s_first_period > 2 * free.full_exhaust_s_first_period
    assert silenced.first_period_max_error_deg > free.first_period_max_error_deg + 0.5


def test_more_outlet_valves_deflate_faster(cases):
    assert cases[(None, 8, 30.0)].first_period_max_error_deg < 0.6 * cases[(None, 4, 30.0)].first_period_max_error_deg
    assert cases[(None, 8, 30.0)].full_exhaust_s_first_period < cases[(None, 4, 30.0)].full_exhaust_s_first_period


def test_a_lower_initial_pressure_needs_no_fast_deflation(cases):
    low, high = cases[(50.0, 4, 15.0)], cases[(50.0, 4, 30.0)]
    assert low.full_exhaust_s_first_period == 0.0
    assert low.first_period_max_error_deg < 0.5 * high.first_period_max_error_deg


def test_white_pressure_noise_turns_into_valve_action():
    rig = rig_conditions(load_config(), 300.0, 10.0)
    quiet, noisy = (c for c in sensor_noise_cases(rig, 26.0) if c.noise_mbar in (0.0, 20.0))
    assert noisy.valve_total_ms > 3 * quiet.valve_total_ms
