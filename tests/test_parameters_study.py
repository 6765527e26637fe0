"""`ppam study parameters`: single plausible changes against the thesis's numbers.
One reduced run (8 simulations) serves every test."""

from __future__ import annotations

import pytest

from ppam_core.config import load_config
from ppam_core.studies.parameters import run_parameters


@pytest.fixture(scope="module")
def study():
    return run_parameters(
        load_config(),
        model_changes=(("m1 4.8 kg", {"model": {"pendulum": {"m1_kg": 4.8}}}),),
        pneumatic_changes=(("none", {}), ("valve C 5", {"model": {"pneumatics": {"valve_c": 5.0}}})),
    )


def test_a_lighter_m1_closes_the_table_4_3_gap_but_opens_one_in_table_4_2(study):
    (m,) = study.model
    assert m.worst_ps < 0.03  # calculated p_s within 3 % of the thesis's 12.6 / 21.4 / 31.7 / 43.2 Nm
    assert m.table42_relative["air_in_mg@32"] < -0.4  # but Table 4.2 at 32 Nm loses almost half its air


def test_four_exhausts_of_l1306_need_a_much_smaller_valve_conductance(study):
    """L1306: on the chirp at 21 Nm four exhausts open above 1.92 Hz. With SPEC's C = 25 one
    exhaust pair vents twice as fast as the required pressure falls, so they never do; with
    C = 5 they do, first near 1.95 Hz, at the price of several times Table 4.2's valve action."""
    default, small = study.pneumatic
    assert default.four_exhausts_ms == 0.0 and default.worst_pressure_error_mbar > -120.0
    assert study.margin.one_pair_fall_bar_s < 1.5 * study.margin.required_fall_bar_s  # both negative
    assert small.four_exhausts_ms > 0.0 and small.first_four_exhausts_hz > 1.92
    assert small.table42_relative["valve_out_ms@16"] > 1.0
