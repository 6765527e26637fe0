"""SimRig: the plant behind counts and volts, reproducible, with its fault hooks."""

import math

import numpy as np
import pytest

from hardware.sim_rig import SensorModel, SimRig
from ppam_core import plant as pl
from ppam_core.config import load_config

CLOSED = np.zeros(8, dtype=np.int64)


def test_encoder_reads_4096_counts_per_revolution():
    rig = SimRig(load_config(sets=["trajectory.amplitude_deg=10"]))
    count = rig.read().encoder_count
    assert count == round(math.radians(10) / (2 * math.pi) * 4096)


def test_each_pressure_channel_has_its_own_offset_and_sensitivity():
    sensors = (SensorModel(0.3, 0.65, 0.0), SensorModel(0.2, 0.75, 0.0))
    rig = SimRig(load_config(), sensors=sensors)
    r = rig.read()
    y = rig.plant.y
    assert r.ai_volts[0] == pytest.approx(0.3 + 0.65 * y[pl.P1] * 1e-5)
    assert r.ai_volts[1] == pytest.approx(0.2 + 0.75 * y[pl.P2] * 1e-5)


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


def test_go_safe_applies_from_the_next_tick():
    rig = SimRig(load_config())
    rig.go_safe()
    assert rig.supply is False and rig.vent is True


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
