"""SimRig: the plant behind counts and volts, reproducible, with its fault hooks."""

import math

import numpy as np
import pytest

from hardware.sim_rig import SensorModel, SimRig
from ppam_core import plant as pl
from ppam_core.config import load_config
from ppam_core.signals import SAFE_SIGNALS

CLOSED = np.zeros(8, dtype=np.int64)


def test_encoder_reads_4096_counts_per_revolution():
    rig = SimRig(load_config(sets=["trajectory.amplitude_deg=10"]))
    count = rig.read().encoder_count
    assert count == round(math.radians(10) / (2 * math.pi) * 4096)


def test_each_pressure_channel_has_its_own_offset_and_sensitivity():
    sensors = (SensorModel(0.3, 0.65, 0.0), SensorModel(0.2, 0.75, 0.0))
    rig = SimRig(load_config(), sensors=sensors)
    rig.hold_reference_pressures(2.5, 3.0)  # bar abs, as the lab's reference regulator sets them
    r = rig.read()
    # by hand: 0.3 V + 0.65 V/bar * 2.5 bar = 1.925 V; 0.2 V + 0.75 V/bar * 3.0 bar = 2.45 V
    assert r.ai_volts[0] == pytest.approx(1.925, abs=1e-12)
    assert r.ai_volts[1] == pytest.approx(2.45, abs=1e-12)


def test_same_seed_same_run_other_seed_other_noise():
    def trace(seed):
        rig = SimRig(load_config(), seed=seed)
        out = []
        for _ in range(50):
            out.append(rig.read().ai_volts.copy())
            rig.write(CLOSED, True, False)
        return np.array(out)

    assert np.array_equal(trace(1), trace(1))
    assert not np.array_equal(trace(1), trace(2))


def test_write_advances_the_plant_by_the_loop_period():
    rig = SimRig(load_config(), period_s=0.004)
    rig.write(CLOSED, True, False)
    assert rig.read().timestamp_s == pytest.approx(0.004)


def test_closed_supply_gives_inlets_no_air_and_vent_empties_the_muscles():
    rig = SimRig(load_config())
    p0 = rig.plant.y[pl.P1]
    inlets = np.array([1, 1, 0, 0, 1, 1, 0, 0], dtype=np.int64)
    for _ in range(20):
        rig.write(inlets, False, False)
    assert rig.plant.y[pl.P1] < p0 * 1.05  # only the volume change moves it
    for _ in range(500):
        rig.write(CLOSED, False, True)
    assert rig.plant.y[pl.P1] < 1.1e5 and rig.plant.y[pl.P2] < 1.1e5


def test_go_safe_moves_no_sim_time_and_the_next_tick_vents_both_muscles():
    rig = SimRig(load_config())
    inlets = np.array([1, 1, 0, 0, 1, 1, 0, 0], dtype=np.int64)
    for _ in range(20):
        rig.write(inlets, True, False)  # pressurise both muscles
    y0, t0 = rig.plant.y.copy(), rig.plant.t_s
    rig.go_safe()  # e.g. from the watchdog thread, between two ticks
    assert np.array_equal(rig.plant.y, y0) and rig.plant.t_s == t0  # sim time moves only with ticks
    assert rig.supply is False and rig.vent is True
    safe = np.array(SAFE_SIGNALS, dtype=np.int64)  # what RigIO writes once tripped
    rig.write(safe, rig.supply, rig.vent)  # the next tick: 1 ms valve delay (inlets still open), then 1 ms venting
    assert rig.plant.t_s == pytest.approx(t0 + 0.002)
    m1 = rig.plant.y[[pl.M1, pl.M2]].copy()
    rig.write(safe, rig.supply, rig.vent)  # a whole tick of open exhausts
    m2 = rig.plant.y[[pl.M1, pl.M2]]
    assert np.all(m2 < m1) and np.all(m2 < y0[[pl.M1, pl.M2]])  # both muscles lose air
    assert np.all(rig.plant.y[[pl.P1, pl.P2]] < y0[[pl.P1, pl.P2]])


def test_leak_fault_lets_a_closed_muscle_lose_air_and_stuck_closed_valve_never_opens():
    rig = SimRig(load_config())
    rig.faults.leak_c_std_l_min_bar = [1.0, 0.0]
    m0 = rig.plant.y[[pl.M1, pl.M2]].copy()
    for _ in range(500):
        rig.write(CLOSED, True, False)
    m1 = rig.plant.y[[pl.M1, pl.M2]]
    assert m1[0] < 0.97 * m0[0] and m1[1] == pytest.approx(m0[1])
    rig.faults.stuck_closed.add(4)
    before = rig.plant.y[pl.M2]
    inlet_a_m2 = np.zeros(8, dtype=np.int64)
    inlet_a_m2[4] = 1
    for _ in range(10):
        rig.write(inlet_a_m2, True, False)
    assert rig.plant.y[pl.M2] == pytest.approx(before)
