"""The encoder plausibility check: a count step is a jump when the joint could not have moved
that far at its fastest plausible speed in the time since the previous check. That time is the
readings' own (RigReading.timestamp_s, given here): set by the test, not raced."""

import math

import numpy as np
import pytest

from hardware.interlock import Interlock, InterlockLimits

OK_VOLTS = np.array([1.5, 1.5])


def check(il: Interlock, count: int, t_s: float) -> bool:
    """One check of a reading taken at `t_s` (s, the rig's clock) with this encoder count."""
    return il.check(2.0, 2.0, OK_VOLTS, False, count, 0.0, t_s)


def counts(rad: float, per_rev: int = 4096) -> int:
    return int(round(rad / (2 * math.pi) * per_rev))


def test_the_step_limit_is_the_max_joint_speed_times_the_tick_period():
    il = Interlock()
    lim = il.limits
    assert lim.max_joint_speed_rad_s == 25.0
    # hand calculation: 25 rad/s * 2 ms = 0.05 rad = 0.05 / (2 pi) * 4096 = 32.595 counts, + 2 of quantisation
    assert il.encoder_step_limit_counts(0.002) == pytest.approx(34.595, abs=1e-3)
    fastest_trajectory_rad_s = math.radians(20.0) * 2 * math.pi * 4.0  # 20 deg at 4 Hz: 8.8 rad/s
    assert lim.max_joint_speed_rad_s > 2.5 * fastest_trajectory_rad_s


def test_a_step_beyond_the_joint_speed_trips_at_2_ms_but_not_at_the_20_ms_idle_monitor():
    step = counts(4.6 * 0.02)  # 60 counts: 4.6 rad/s over 20 ms (a post-run swing), 46 rad/s over 2 ms
    fast = Interlock()  # 2 ms by default (the run's sample time)
    assert not check(fast, 1000, 0.0)
    assert check(fast, 1000 + step, 0.002)
    assert fast.trip_record.reason == "encoder_jump"
    assert fast.trip_record.detail["step_counts"] == step and fast.trip_record.detail["dt_s"] == 0.002
    idle = Interlock()
    idle.set_tick_period(0.02)  # what RigService declares for the card's idle monitor (Rig.idle_period_s)
    assert not check(idle, 1000, 0.0)
    for k in (1, 2):
        assert not check(idle, 1000 + k * step, k * 0.02)
    assert check(idle, 1000 + 2 * step + 1000, 0.06)  # 1000 counts in 20 ms: 77 rad/s


def test_two_checks_in_the_same_instant_are_judged_by_the_declared_tick_period():
    il = Interlock()  # readings with one timestamp: dt is the 2 ms tick, never zero
    assert not check(il, 0, 1.0)
    assert not check(il, 34, 1.0)  # 34 counts <= 34.6 allowed in 2 ms
    assert check(il, 34 + 35, 1.0)


def test_a_late_check_is_judged_by_the_time_since_the_previous_one():
    il = Interlock()
    assert not check(il, 0, 0.0)
    # the loop was held up: the real joint kept moving for 20 ms before the next reading
    assert not check(il, counts(4.6 * 0.02), 0.02)  # 60 counts: 4.6 rad/s over 20 ms
    assert check(il, counts(4.6 * 0.02) + 60, 0.022)  # the same step in the next 2 ms is a jump


def test_counts_per_rev_scale_the_limit_and_a_rebase_forgets_the_previous_count():
    fine = Interlock(InterlockLimits(encoder_counts_per_rev=65536))
    assert not check(fine, 0, 0.0)
    assert not check(fine, 400, 0.002)  # 400 of 65536 counts in 2 ms: 19 rad/s, below the limit
    coarse = Interlock(InterlockLimits(encoder_counts_per_rev=1024))
    assert not check(coarse, 0, 0.0)
    assert check(coarse, 400, 0.002)
    il = Interlock()
    assert not check(il, 0, 0.0)
    il.rebase_encoder()  # e.g. a new run re-zeroed at the index
    assert not check(il, 3000, 0.002)
    assert not check(il, 3010, 0.004)
