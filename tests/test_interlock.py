"""Software interlocks (SPEC §11): clamp, trips, latch, the inlet/exhaust exclusion."""

import math

import numpy as np
import pytest

from hardware.calibration import nominal_calibration
from hardware.channel_map import load_channel_map
from hardware.interlock import Interlock, InterlockLimits, InterlockTripped, check_pressure_clamp, enforce_exclusive
from hardware.rig_io import RigIO
from hardware.sim_rig import SimRig
from ppam_core import plant as pl
from ppam_core.config import ConfigError, load_config
from ppam_core.signals import SAFE_SIGNALS
from server.control.rig_service import rig_interlock

OK_VOLTS = np.array([1.5, 1.5])


def healthy(il: Interlock, p1=2.0, p2=2.0, volts=OK_VOLTS, estop=False, count=0, theta=0.0, t_s=0.0) -> bool:
    return il.check(p1, p2, volts, estop, count, theta, t_s)


def test_trip_closes_inlets_opens_exhausts_and_latches():
    il = Interlock()
    out = np.zeros(8, dtype=np.int64)
    commanded = np.array([1, 1, 0, 0, 1, 0, 0, 0], dtype=np.int64)
    assert il.gate(commanded, out) == (True, False)
    assert out.tolist() == commanded.tolist()
    assert il.trip("estop")
    supply, vent = il.gate(commanded, out)
    assert out.tolist() == list(SAFE_SIGNALS) == [0, 0, 1, 1, 0, 0, 1, 1]
    assert (supply, vent) == (False, True)
    assert healthy(il)  # latched: healthy measurements do not clear it
    assert not il.trip("overpressure")  # the first cause is kept
    assert il.trip_record.reason == "estop"
    il.reset()
    assert not il.tripped and il.gate(commanded, out) == (True, False)


def test_inlet_and_exhaust_of_one_muscle_never_open_together():
    for bits in range(256):
        s = np.array([(bits >> i) & 1 for i in range(8)], dtype=np.int64)
        enforce_exclusive(s)
        for base in (0, 4):
            assert not ((s[base] or s[base + 1]) and (s[base + 2] or s[base + 3]))
    s = np.array([1, 0, 1, 0, 1, 0, 0, 0], dtype=np.int64)
    assert enforce_exclusive(s) == 1
    assert s.tolist() == [0, 0, 1, 0, 1, 0, 0, 0]  # the exhaust (safe side) wins


def test_trips_at_a_measured_4_5_bar_abs_not_below():
    il = Interlock()
    assert not healthy(il, p1=4.49, p2=2.0)
    assert healthy(il, p1=2.0, p2=4.5)
    assert il.trip_record.reason == "overpressure"
    with pytest.raises(InterlockTripped):
        il.reset()  # still at 4.5
    healthy(il, p1=2.0, p2=3.0)
    il.reset()


def test_sensor_out_of_electrical_range_trips():
    il = Interlock()
    assert healthy(il, volts=np.array([0.02, 1.5]))
    assert il.trip_record.reason == "sensor_range"


def test_estop_input_trips_and_reset_is_refused_while_it_is_held():
    il = Interlock()
    assert healthy(il, estop=True)
    assert il.trip_record.reason == "estop_input"
    with pytest.raises(InterlockTripped, match="e-stop"):
        il.reset()
    healthy(il, estop=False)
    il.reset()
    assert not il.tripped


def test_encoder_jump_and_angle_out_of_range_trip():
    il = Interlock()
    assert not healthy(il, count=100)
    assert not healthy(il, count=120)
    assert healthy(il, count=400)
    assert il.trip_record.reason == "encoder_jump"
    il2 = Interlock()
    assert healthy(il2, theta=math.radians(45))
    assert il2.trip_record.reason == "angle_range"


def test_repeated_overruns_trip_isolated_ones_do_not():
    il = Interlock(InterlockLimits(overrun_trip=5, overrun_window_ticks=250))
    for tick in range(0, 5000, 300):  # one miss every 300 ticks
        assert not il.note_overrun(tick)
    for tick in range(6000, 6004):  # four misses in a row: one short of the policy
        assert not il.note_overrun(tick)
    assert il.note_overrun(6004)
    assert il.tripped and il.trip_record.reason == "overrun"
    assert il.trip_record.detail == {"misses": 5, "window_ticks": 250}


def test_five_misses_spread_over_more_than_the_window_do_not_trip():
    il = Interlock(InterlockLimits(overrun_trip=5, overrun_window_ticks=250))
    for tick in (0, 60, 120, 180, 250, 310):  # any five of them span >= 250 ticks
        assert not il.note_overrun(tick)


def test_without_an_overrun_policy_missed_deadlines_never_trip():
    il = Interlock(InterlockLimits(overrun_trip=None))  # the simulated rig's policy
    assert not any(il.note_overrun(tick) for tick in range(10_000))
    assert not il.tripped


def test_overruns_of_an_earlier_run_do_not_count_in_the_next():
    il = Interlock(InterlockLimits(overrun_trip=5, overrun_window_ticks=250))
    for tick in (9000, 9100, 9200, 9300):  # late in the previous run: 4 misses
        assert not il.note_overrun(tick)
    il.clear_overruns()  # the next run starts at tick 0
    assert not il.note_overrun(10)  # one miss: the earlier four are not in its window
    for tick in (20, 30, 40):
        assert not il.note_overrun(tick)
    assert il.note_overrun(50)  # its own fifth miss within 250 ticks trips it


def test_the_rig_refuses_a_pressure_clamp_within_half_a_bar_of_its_trip():
    """4.5 bar abs trip - 0.5 bar margin = 4.0 bar abs: 3.0 bar gauge at 1 bar atm is the most."""
    check_pressure_clamp(3.0, 1.0)
    check_pressure_clamp(2.5, 1.5)
    for p_max, atm in ((3.01, 1.0), (3.5, 1.0), (3.0, 1.1)):
        with pytest.raises(ConfigError, match=r"controller\.pressure_max_bar .*at most .* bar gauge"):
            check_pressure_clamp(p_max, atm)


def test_offline_studies_may_set_the_clamp_up_to_the_thesis_3_5_bar():
    assert load_config(sets=["controller.pressure_max_bar=3.5"]).controller.pressure_max_bar == 3.5
    with pytest.raises(ConfigError, match=r"controller\.pressure_max_bar.*3\.5"):
        load_config(sets=["controller.pressure_max_bar=3.6"])


def guarded_sim_rig():
    rig = SimRig(load_config())
    rig.configure_period(0.002)
    return rig, RigIO(rig, rig_interlock(rig, load_config()), nominal_calibration(load_channel_map()))


def test_stuck_open_inlet_trips_within_one_tick_of_crossing_4_5_bar_abs():
    rig, io = guarded_sim_rig()
    rig.faults.stuck_open.add(0)  # muscle 1 inlet A
    closed = np.zeros(8, dtype=np.int64)
    true_p = []
    for _ in range(5000):
        m = io.measure()
        true_p.append(rig.plant.y[2] * 1e-5)
        if m.tripped:
            break
        io.apply(closed)
    assert io.interlock.trip_record.reason == "overpressure"
    crossed = next(i for i, p in enumerate(true_p) if p >= 4.5)
    assert len(true_p) - 1 - crossed <= 1
    io.apply(closed)
    for _ in range(200):  # supply closed + vented: the pressure falls although the inlet is stuck
        io.measure()
        io.apply(closed)
    assert rig.plant.y[2] * 1e-5 < 4.0


def test_open_wire_sensor_and_encoder_miscount_trip_the_rig():
    rig, io = guarded_sim_rig()
    closed = np.zeros(8, dtype=np.int64)
    io.measure()
    io.apply(closed)
    rig.faults.open_wire.add(2)
    assert io.measure().tripped and io.interlock.trip_record.reason == "sensor_range"
    rig.faults.open_wire.clear()
    io.measure()
    io.interlock.reset()
    io.measure()
    rig.faults.encoder_offset_counts = 200  # a 17.6 deg jump between two 2 ms ticks
    assert io.measure().tripped and io.interlock.trip_record.reason == "encoder_jump"


def test_a_swing_over_the_idle_monitors_50_ms_tick_is_no_encoder_jump_at_a_procedures_first_2_ms_check():
    # The simulated plant moves one configured period per write, whatever the wall clock does: a
    # procedure's first check can come 1 ms of wall time after an idle tick whose write moved the
    # plant 50 ms. Judged by wall time, a vented pendulum's swing after an e-stop was a jump (seen
    # on a loaded host: the valve test after a reset refused, "interlock tripped: reset first").
    rig, io = guarded_sim_rig()
    rig.configure_period(rig.idle_period_s)  # what the rig service's idle tick declares
    io.interlock.set_tick_period(rig.idle_period_s)
    io.measure()
    rig.plant.y[pl.OMEGA] = 3.0  # rad/s: 0.15 rad, ~98 counts, in the 50 ms the idle tick's write moves the plant
    io.apply(io.safe_signals)
    io.interlock.set_tick_period(0.002)  # the procedure's ticks
    assert not io.measure().tripped, io.interlock.trip_record
    rig.configure_period(0.002)
    rig.faults.encoder_offset_counts = 200  # and a real jump within one 2 ms tick still trips
    io.apply(io.closed_signals)
    assert io.measure().tripped and io.interlock.trip_record.reason == "encoder_jump"
