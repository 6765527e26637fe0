"""`ppam study bangbang-levels`: the search over the six levels a..f (future work, L1572)."""

from __future__ import annotations

import pytest

from ppam_core.bangbang import levels_from_config
from ppam_core.config import load_config
from ppam_core.studies.bangbang_levels import candidates, run_bangbang_levels, table_4_4_mbar, with_levels

TABLE_4_4_HIGH = (-120.0, -30.0, -25.0, 25.0, 30.0, 120.0)


def test_the_search_starts_from_the_controllers_own_table_4_4():
    low, high = table_4_4_mbar()
    assert high == TABLE_4_4_HIGH
    assert low == (-120.0, -60.0, -40.0, 40.0, 60.0, 120.0)


def test_candidates_move_one_level_in_5_mbar_steps_and_keep_the_order():
    moved = candidates(TABLE_4_4_HIGH, 2, (0.5, 0.75, 1.5, 2.0))  # c = -25; -37.5 and -50 would pass b
    assert moved == [(-120.0, -30.0, -10.0, 25.0, 30.0, 120.0), (-120.0, -30.0, -20.0, 25.0, 30.0, 120.0)]
    for lv in moved + candidates(TABLE_4_4_HIGH, 3, (0.5, 2.0)) + candidates(TABLE_4_4_HIGH, 0, (0.1, 3.0)):
        a, b, c, d, e, f = lv
        assert a <= b <= c < 0 < d <= e <= f and all(x % 5 == 0 for x in lv)


def test_a_level_set_reaches_the_controller_as_a_custom_table():
    cfg = with_levels(load_config(), (-100.0, -40.0, -20.0, 15.0, 35.0, 90.0))
    lv = levels_from_config(cfg.controller.bangbang)
    assert lv.low == lv.high == pytest.approx((-0.1, -0.04, -0.02, 0.015, 0.035, 0.09))


def test_one_round_at_one_frequency_keeps_the_tracking_bound_and_never_costs_more_than_table_4_4():
    result = run_bangbang_levels(load_config(None, ["controller.kp=300", "controller.kd=10"]),
                                 frequencies_hz=[1.75], rounds=1, factors=(0.5,))
    (f,) = result.frequencies
    assert f.best.rms_error_deg <= f.table_4_4.rms_error_deg
    assert f.best.exergy_in_j <= f.table_4_4.exergy_in_j and f.saving >= 0.0
    assert len(f.trials) >= 2 + 4  # Table 4.4, the start, and at least four moved sets
