"""The valve-signal layout of SPEC §5: 4 signals per muscle, an exhaust signal drives 2 valves."""

import numpy as np
import pytest

from ppam_core.signals import (
    N_SIGNALS,
    SAFE_SIGNALS,
    SIGNAL_NAMES,
    open_valve_counts,
    signal_index,
    valve_counts_of,
    write_valve_counts,
)


def test_signal_names_follow_muscle_then_inlet_a_inlet_b_exhaust_a_exhaust_b():
    assert SIGNAL_NAMES == ("m1_inlet_a", "m1_inlet_b", "m1_exhaust_a", "m1_exhaust_b",
                            "m2_inlet_a", "m2_inlet_b", "m2_exhaust_a", "m2_exhaust_b")
    assert [signal_index(m, k) for m in (1, 2) for k in ("inlet_a", "inlet_b", "exhaust_a", "exhaust_b")] == list(range(8))


@pytest.mark.parametrize(("muscle", "kind"), [(0, "inlet_a"), (3, "inlet_a"), (1, "exhaust_c")])
def test_an_unknown_signal_is_refused_naming_the_allowed_ones(muscle, kind):
    with pytest.raises(ValueError, match="inlet_a|inlet_b|exhaust_a|exhaust_b"):
        signal_index(muscle, kind)


@pytest.mark.parametrize(("inlets", "exhausts"), [(0, 0), (1, 0), (2, 0), (0, 2), (0, 4)])
def test_open_valve_counts_are_inlets_0_1_2_and_exhausts_0_2_4(inlets, exhausts):
    signals = np.zeros(N_SIGNALS, dtype=np.int64)
    write_valve_counts(signals, 2, inlets, exhausts)
    assert signals[:4].sum() == 0
    assert open_valve_counts(signals, 2) == (inlets, exhausts)
    # one exhaust signal opens a pair of valves: 4 exhaust valves are 2 signals
    assert signals[4:6].sum() == inlets and signals[6:].sum() == exhausts // 2


def test_the_safe_state_opens_all_four_exhausts_and_no_inlet_of_each_muscle():
    safe = np.array(SAFE_SIGNALS)
    assert open_valve_counts(safe, 1) == (0.0, 4.0) and open_valve_counts(safe, 2) == (0.0, 4.0)
    inlets, exhausts = valve_counts_of(np.tile(safe, (3, 1)), 1)
    assert inlets.tolist() == [0, 0, 0] and exhausts.tolist() == [4, 4, 4]
