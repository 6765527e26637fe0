"""NidaqRig against a TEST DOUBLE of the nidaqmx task API (tests/doubles/fake_nidaqmx.py), plus
tests for a real or NI-simulated device (`pytest -m nidaq`, deselected by default)."""

import os

import numpy as np
import pytest
from doubles.fake_nidaqmx import CountDirection, EncoderType, FakeNidaqmx, TerminalConfiguration

from hardware.channel_map import load_channel_map, parse_channel_map
from hardware.nidaq_rig import NidaqRig
from ppam_core.config import ConfigError
from ppam_core.signals import SAFE_SIGNALS


def thesis_rig():
    fake = FakeNidaqmx()
    fake.inputs.update({"Dev1/ai6": 1.6, "Dev1/ai7": 1.7, "Dev1/ctr0": 12})
    return fake, NidaqRig(load_channel_map("thesis_at_mio_16e_10"), nidaqmx_module=fake)


def test_thesis_wiring_ai6_ai7_nrse_counter_with_hardware_up_down():
    fake, rig = thesis_rig()
    ai = fake.task("ppam_pressure")
    assert [c.physical for c in ai.channels] == ["Dev1/ai6", "Dev1/ai7"]
    assert all(c.options["terminal_config"] is TerminalConfiguration.NRSE for c in ai.channels)
    (ci,) = fake.task("ppam_encoder").channels
    assert ci.options["method"] == "count_edges"
    assert ci.options["count_direction"] is CountDirection.EXTERNAL_SOURCE
    assert ci.attributes["ci_count_edges_dir_term"] == "/Dev1/P0.6"


def test_thesis_valves_on_dio_lines_without_dio6_and_ao0_as_a_0_5_v_line():
    fake, rig = thesis_rig()
    lines = [c.physical for c in fake.task("ppam_valves_do").channels]
    assert lines == [f"Dev1/port0/line{i}" for i in (0, 1, 2, 3, 4, 5, 7)]
    assert [c.physical for c in fake.task("ppam_valves_ao").channels] == ["Dev1/ao0"]
    rig.write(np.array([1, 0, 0, 0, 0, 0, 0, 1]), True, False)
    assert fake.task("ppam_valves_do").writes[-1] == [True, False, False, False, False, False, False]
    assert fake.task("ppam_valves_ao").writes[-1] == [5.0]


def test_opening_goes_safe_first_and_close_goes_safe_then_releases_every_task():
    fake, rig = thesis_rig()
    safe_do = [bool(SAFE_SIGNALS[i]) for i in range(7)]
    assert fake.task("ppam_valves_do").writes[0] == safe_do
    assert fake.task("ppam_valves_ao").writes[0] == [5.0]  # m2 exhaust B open
    rig.write(np.array([1, 1, 0, 0, 1, 1, 0, 0]), True, False)
    rig.close()
    assert fake.task("ppam_valves_do").writes[-1] == safe_do
    writes = [e for e in fake.log if e[0] == "write"]
    closes = [i for i, e in enumerate(fake.log) if e[0] == "close"]
    assert fake.log.index(writes[-1]) < min(closes)
    assert all(t.closed for t in fake.tasks)


def test_a_write_never_opens_inlet_and_exhaust_of_one_muscle():
    fake, rig = thesis_rig()
    rig.write(np.array([1, 0, 1, 0, 0, 0, 0, 0]), True, False)
    assert fake.task("ppam_valves_do").writes[-1][:4] == [False, False, True, False]


def test_read_gives_volts_and_signed_counts_of_the_24_bit_up_down_counter():
    fake, rig = thesis_rig()
    r = rig.read()
    assert r.ai_volts.tolist() == [1.6, 1.7] and r.encoder_count == 12 and not r.estop
    fake.inputs["Dev1/ctr0"] = (1 << 24) - 5
    assert rig.read().encoder_count == -5
    assert np.isnan(rig.read().omega_rad_s)


def test_modern_map_angular_encoder_x4_with_index_rezero_supply_vent_and_estop():
    fake = FakeNidaqmx()
    fake.inputs.update({"Dev1/ai0": 1.0, "Dev1/ai1": 1.0, "Dev1/ctr0": 3.0, "Dev1/port1/line2": True})
    rig = NidaqRig(load_channel_map("modern_x_series"), nidaqmx_module=fake)
    (ci,) = fake.task("ppam_encoder").channels
    assert ci.options["method"] == "ang_encoder" and ci.options["decoding_type"] is EncoderType.X_4
    assert ci.options["zidx_enable"] is True and ci.options["pulses_per_rev"] == 1024
    do = fake.task("ppam_valves_do")
    assert [c.physical for c in do.channels][-2:] == ["Dev1/port1/line0", "Dev1/port1/line1"]
    assert do.writes[0][-2:] == [False, True]  # supply closed, vent open
    rig.write(np.zeros(8, dtype=np.int64), True, False)
    assert do.writes[-1][-2:] == [True, False]
    assert rig.read().estop is False  # normally closed contact reads 1
    fake.inputs["Dev1/port1/line2"] = False
    assert rig.read().estop is True


def test_a_failure_while_opening_releases_what_was_opened():
    fake = FakeNidaqmx()
    fake.fail_writes = True
    with pytest.raises(RuntimeError, match="injected"):
        NidaqRig(load_channel_map(), nidaqmx_module=fake)
    assert fake.tasks and all(t.closed for t in fake.tasks)


def test_channel_map_errors_name_the_key():
    text = load_channel_map.__globals__["MAPS_DIR"].joinpath("thesis_at_mio_16e_10.toml").read_text()
    with pytest.raises(ConfigError, match="m2_exhaust_b"):
        parse_channel_map(text.replace("m2_exhaust_b = ", "m2_exhaust_c = "))


@pytest.mark.nidaq
def test_real_or_ni_simulated_device_opens_reads_and_closes_safe():
    """Needs NI-DAQmx with a device (a simulated one from NI MAX will do); PPAM_NIDAQ_MAP names
    the channel map (default: the thesis wiring on Dev1)."""
    nidaqmx = pytest.importorskip("nidaqmx")
    rig = NidaqRig(load_channel_map(os.environ.get("PPAM_NIDAQ_MAP", "thesis_at_mio_16e_10")), nidaqmx_module=nidaqmx)
    try:
        r = rig.read()
        assert r.ai_volts.shape == (2,)
        rig.write(np.zeros(8, dtype=np.int64), True, False)
    finally:
        rig.close()
