"""The pressure sensors' keys: sensors.pressure_noise_mbar, pressure_accuracy_mbar, adc_bits
(the CPC100AFC's noise and accuracy, L794, and the card's converter), offline and on the
simulated rig."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.channel_map import PressureChannel
from hardware.sim_rig import SensorModel, SimRig
from ppam_core.config import load_config, with_updates
from ppam_core.lockstep import LANES, simulate_many
from ppam_core.params import plant_params
from ppam_core.plant import PlantParams
from ppam_core.records import SIGNAL_COLUMNS
from ppam_core.sensors import (
    NOMINAL_OFFSET_V,
    NOMINAL_SENSITIVITY_V_PER_BAR,
    PressureSensorParams,
    measured_pressures_bar,
    pressure_sensor_params,
)
from ppam_core.simulate import simulate
from ppam_core.studies.sweep import sweep_config

CLOSED = np.zeros(8, dtype=np.int64)
SHORT = ["run.duration_s=2.5", "energy.start_s=1"]


def _readings(sp: PressureSensorParams, n: int, p1_bar: float = 2.5, p2_bar: float = 3.0) -> np.ndarray:
    return np.array([measured_pressures_bar(sp, k, p1_bar, p2_bar) for k in range(n)])


def test_sensor_noise_is_white_with_the_configured_deviation_and_no_bias():
    r = _readings(pressure_sensor_params(20.0, 0.0, None, 0), 4000)
    err = r - np.array([2.5, 3.0])
    assert err.std(axis=0) == pytest.approx([0.020, 0.020], rel=0.06)
    assert np.abs(err.mean(axis=0)).max() < 0.002
    assert abs(np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1]) < 0.05  # white: no correlation from sample to sample
    assert abs(np.corrcoef(err[:, 0], err[:, 1])[0, 1]) < 0.05  # each sensor its own noise


def test_accuracy_is_a_fixed_offset_per_sensor_within_its_bound_drawn_from_the_seed():
    sp = pressure_sensor_params(0.0, 20.0, None, 3)
    r = _readings(sp, 50)
    offsets = r[0] - np.array([2.5, 3.0])
    assert np.all(r == r[0])  # fixed over the run
    assert np.all(np.abs(offsets) <= 0.020) and offsets[0] != offsets[1]
    assert pressure_sensor_params(0.0, 20.0, None, 3) == sp
    assert pressure_sensor_params(0.0, 20.0, None, 4).offset1_bar != sp.offset1_bar


def test_the_converter_reads_codes_of_its_range_over_two_to_the_bits():
    sp = pressure_sensor_params(0.0, 0.0, 12, 0)
    lsb_v = 10.0 / 4096  # the channel map's 0-10 V over 12 bits
    volts = NOMINAL_OFFSET_V + NOMINAL_SENSITIVITY_V_PER_BAR * _readings(sp, 1, 2.5001, 3.0004)[0]
    assert np.allclose(volts / lsb_v, np.round(volts / lsb_v), atol=1e-9)
    assert sp.lsb_bar == pytest.approx(lsb_v / 0.7)
    assert np.abs(_readings(sp, 1, 2.5001, 3.0004)[0] - [2.5001, 3.0004]).max() <= sp.lsb_bar / 2 + 1e-12


def test_the_nominal_chain_is_the_channel_maps_default():
    ch = PressureChannel(muscle=1, channel="ai0")
    assert (ch.offset_v, ch.sensitivity_v_per_bar) == (NOMINAL_OFFSET_V, NOMINAL_SENSITIVITY_V_PER_BAR)
    assert (SensorModel().offset_v, SensorModel().sensitivity_v_per_bar) == (ch.offset_v, ch.sensitivity_v_per_bar)


def test_defaults_leave_the_plant_and_a_default_run_as_they_were():
    cfg = load_config(None, [*SHORT, "sensors.ideal=false"])
    prm = plant_params(cfg)
    sp = prm.sensors
    assert not sp.active and (sp.noise_bar, sp.offset1_bar, sp.offset2_bar, sp.lsb_bar) == (0.0, 0.0, 0.0, 0.0)
    # the plant without the fields the keys added: their no-op values, bit for bit
    before = PlantParams(*prm[:7])
    a, b = simulate(cfg), simulate(cfg, plant=before)
    assert np.array_equal(a.records, b.records) and a.energy == b.energy


def test_sensor_keys_change_only_the_controllers_reading_and_only_with_non_ideal_sensors():
    ideal = load_config(None, SHORT)
    noisy_ideal = load_config(None, [*SHORT, "sensors.pressure_noise_mbar=20", "sensors.pressure_accuracy_mbar=20",
                                     "sensors.adc_bits=12"])
    assert np.array_equal(simulate(ideal).records, simulate(noisy_ideal).records)  # the thesis's ideal sensors
    rig = [*SHORT, "sensors.ideal=false"]
    quiet = simulate(load_config(None, rig))
    noisy = simulate(load_config(None, [*rig, "sensors.pressure_noise_mbar=20"]))
    assert not np.array_equal(quiet.records, noisy.records)
    # the plant itself is the same: the same state integrates to the same records at the first sample
    assert np.array_equal(quiet.records[0, :4], noisy.records[0, :4])
    again = simulate(load_config(None, [*rig, "sensors.pressure_noise_mbar=20"]))
    assert np.array_equal(noisy.records, again.records)  # seeded
    other = simulate(load_config(None, [*rig, "sensors.pressure_noise_mbar=20", "sensors.noise_seed=1"]))
    assert not np.array_equal(noisy.records, other.records)


def _rest_volts(sets: list[str], n: int = 400, seed: int = 0) -> np.ndarray:
    rig = SimRig(load_config(None, sets), seed=seed)
    rig.hold_reference_pressures(2.5, 3.0)
    out = []
    for _ in range(n):
        out.append(rig.read().ai_volts.copy())
    return np.array(out)


def test_on_the_simulated_rig_the_defaults_keep_its_sensors():
    rig = SimRig(load_config())
    assert rig.run_sensors == rig.sensors


def test_on_the_simulated_rig_noise_adds_to_the_amplifiers_and_accuracy_shifts_each_channel():
    base = _rest_volts([])
    noisy = _rest_volts(["sensors.pressure_noise_mbar=20"])
    expected = np.hypot(0.002, 0.7 * 0.020)
    assert noisy.std(axis=0) == pytest.approx([expected, expected], rel=0.1)
    assert noisy.mean(axis=0) == pytest.approx(base.mean(axis=0), abs=0.003)
    shifted = _rest_volts(["sensors.pressure_accuracy_mbar=20"])
    delta_bar = (shifted.mean(axis=0) - base.mean(axis=0)) / 0.7
    assert np.all(np.abs(delta_bar) <= 0.020 + 1e-9) and abs(delta_bar[0] - delta_bar[1]) > 1e-4
    # the same seed draws the same offsets as offline
    sp = pressure_sensor_params(0.0, 20.0, None, 0)
    assert delta_bar == pytest.approx([sp.offset1_bar, sp.offset2_bar], abs=1e-12)


def test_on_the_simulated_rig_the_converter_reads_codes_over_the_channel_range():
    v = _rest_volts(["sensors.adc_bits=12"], n=50)
    codes = v / (10.0 / 4096)
    assert np.allclose(codes, np.round(codes), atol=1e-9)


def test_in_lockstep_lanes_each_simulation_reads_its_own_noise():
    base = load_config(None, ["run.duration_s=2", "energy.start_s=0.5", "sensors.ideal=false",
                              "sensors.pressure_noise_mbar=10", "sensors.pressure_accuracy_mbar=20", "sensors.adc_bits=12"])
    configs = [sweep_config(base, 1.75, ps) for ps in np.linspace(8.0, 40.0, LANES)]
    configs = [with_updates(c, {"trajectory": {"amplitude_deg": 5.0}}) for c in configs]
    for lane, cfg in zip(simulate_many(configs), configs, strict=True):
        alone = simulate(cfg)
        assert np.array_equal(lane.records[:, SIGNAL_COLUMNS], alone.records[:, SIGNAL_COLUMNS])
        assert lane.energy.as_dict()["accumulated"]["air_in_mg"]["total"] == pytest.approx(
            alone.energy.as_dict()["accumulated"]["air_in_mg"]["total"], rel=1e-9)
