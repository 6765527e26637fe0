"""NidaqRig through NI's real `nidaqmx` package with its C layer replaced by a recorder (TEST
DOUBLE, tests/doubles/fake_nidaqmx.py), plus tests for a real or NI-simulated device
(`pytest -m nidaq`, deselected by default; they skip with the reason when there is none)."""

import inspect
import os

import nidaqmx
import nidaqmx.errors
import numpy as np
import pytest
from doubles.fake_nidaqmx import FakeNidaqmx, RecordingInterpreter
from nidaqmx._base_interpreter import BaseInterpreter
from nidaqmx.constants import CountDirection, EncoderType, LineGrouping, TerminalConfiguration

from hardware.channel_map import load_channel_map, parse_channel_map
from hardware.interlock import Interlock, InterlockLimits
from hardware.nidaq_rig import NidaqError, NidaqRig, NidaqUnavailable
from hardware.rig_io import RigIO
from ppam_core.config import ConfigError, build_config
from ppam_core.controller import Controller
from ppam_core.params import resolve
from ppam_core.signals import SAFE_SIGNALS
from server.control.programs import run_experiment

CI_COUNT_EDGES_DIR_TERM = 0x21E1  # DAQmx_CI_CountEdges_DirTerm
THESIS_INPUTS = {"Dev1/ai6": 1.6, "Dev1/ai7": 1.7, "Dev1/ctr0": 12}
MODERN_INPUTS = {"Dev1/ai0": 1.0, "Dev1/ai1": 1.0, "Dev1/ctr0": 3.0, "Dev1/port1/line2": True}


def make_rig(name="thesis_at_mio_16e_10", inputs=THESIS_INPUTS):
    fake = FakeNidaqmx()
    fake.inputs.update(inputs)
    return fake, NidaqRig(load_channel_map(name), nidaqmx_module=fake)


def test_the_double_has_the_real_packages_signatures_constants_and_readers():
    ours = {n for n, f in vars(RecordingInterpreter).items() if callable(f) and not n.startswith("_")}
    assert ours, "the recorder implements C functions explicitly"
    for name in ours:
        assert inspect.signature(getattr(RecordingInterpreter, name)) == inspect.signature(getattr(BaseInterpreter, name)), name
    assert inspect.signature(FakeNidaqmx.Task).parameters.keys() - {"self"} == inspect.signature(nidaqmx.Task).parameters.keys()
    assert FakeNidaqmx.constants is nidaqmx.constants and FakeNidaqmx.stream_readers is nidaqmx.stream_readers
    with pytest.raises(AttributeError, match="no C function"):
        RecordingInterpreter(FakeNidaqmx()).DAQmxNotAFunction  # noqa: B018


def test_the_double_rejects_a_wrong_keyword_attribute_or_enum_as_the_real_package_does():
    task = FakeNidaqmx().Task("ppam_strict")
    with pytest.raises(TypeError):
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0", terminal_configuration=TerminalConfiguration.NRSE)
    with pytest.raises(AttributeError):  # an int where NI's API takes the enum
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0", terminal_config=TerminalConfiguration.NRSE.value)
    chan = task.ci_channels.add_ci_count_edges_chan("Dev1/ctr0")
    with pytest.raises(AttributeError):  # channels have __slots__: no made-up attribute
        chan.ci_count_edges_direction_term = "/Dev1/P0.6"


def test_thesis_wiring_ai6_ai7_nrse_counter_with_hardware_up_down():
    fake, rig = make_rig()
    ai = fake.task("ppam_pressure")
    assert [c.physical for c in ai.channels] == ["Dev1/ai6", "Dev1/ai7"]
    assert all(c.options["terminal_config"] == TerminalConfiguration.NRSE.value for c in ai.channels)
    (ci,) = fake.task("ppam_encoder").channels
    assert ci.method == "create_ci_count_edges_chan"
    assert ci.options["count_direction"] == CountDirection.EXTERNAL_SOURCE.value
    assert ci.attributes[CI_COUNT_EDGES_DIR_TERM] == "/Dev1/P0.6"


def test_thesis_valves_on_dio_lines_without_dio6_and_ao0_as_a_0_5_v_line():
    fake, rig = make_rig()
    do = fake.task("ppam_valves_do")
    assert [c.physical for c in do.channels] == [f"Dev1/port0/line{i}" for i in (0, 1, 2, 3, 4, 5, 7)]
    assert all(c.options["line_grouping"] == LineGrouping.CHAN_PER_LINE.value for c in do.channels)
    assert [c.physical for c in fake.task("ppam_valves_ao").channels] == ["Dev1/ao0"]
    rig.write(np.array([1, 0, 0, 0, 0, 0, 0, 1]), True, False)
    assert do.writes[-1] == [True, False, False, False, False, False, False]
    assert fake.task("ppam_valves_ao").writes[-1] == [5.0]


def test_opening_goes_safe_first_and_close_goes_safe_then_releases_every_task():
    fake, rig = make_rig()
    safe_do = [bool(SAFE_SIGNALS[i]) for i in range(7)]
    assert fake.task("ppam_valves_do").writes[0] == safe_do
    assert fake.task("ppam_valves_ao").writes[0] == [5.0]  # m2 exhaust B open
    rig.write(np.array([1, 1, 0, 0, 1, 1, 0, 0]), True, False)
    rig.close()
    assert fake.task("ppam_valves_do").writes[-1] == safe_do
    calls = fake.calls()
    last_write = max(i for i, c in enumerate(calls) if c.startswith("write_"))
    assert last_write < calls.index("clear_task")
    assert all(t.closed for t in fake.tasks)


def test_a_write_never_opens_inlet_and_exhaust_of_one_muscle():
    fake, rig = make_rig()
    rig.write(np.array([1, 0, 1, 0, 0, 0, 0, 0]), True, False)
    assert fake.task("ppam_valves_do").writes[-1][:4] == [False, False, True, False]


def test_read_gives_volts_and_signed_counts_of_the_24_bit_up_down_counter():
    fake, rig = make_rig()
    r = rig.read()
    assert r.ai_volts.tolist() == [1.6, 1.7] and r.encoder_count == 12 and not r.estop
    fake.inputs["Dev1/ctr0"] = (1 << 24) - 5
    assert rig.read().encoder_count == -5
    assert np.isnan(rig.read().omega_rad_s)


def test_modern_map_angular_encoder_x4_with_index_rezero_supply_vent_and_estop():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    (ci,) = fake.task("ppam_encoder").channels
    assert ci.method == "create_ci_ang_encoder_chan" and ci.options["decoding_type"] == EncoderType.X_4.value
    assert ci.options["zidx_enable"] is True and ci.options["pulses_per_rev"] == 1024
    sv = fake.task("ppam_supply_vent")
    assert [c.physical for c in sv.channels] == ["Dev1/port1/line0", "Dev1/port1/line1"]
    assert sv.writes[0] == [False, True]  # supply closed, vent open
    rig.write(np.zeros(8, dtype=np.int64), True, False)
    assert sv.writes[-1] == [True, False]
    assert rig.read().estop is False  # normally closed contact reads 1
    fake.inputs["Dev1/port1/line2"] = False
    assert rig.read().estop is True


@pytest.mark.parametrize("name, inputs, per_tick, once", [
    ("thesis_at_mio_16e_10", THESIS_INPUTS, 4, 0),  # AI, counter, DO, AO
    ("modern_x_series", MODERN_INPUTS, 4, 1),  # AI, counter, e-stop DI, DO; supply/vent once, when they change
])
def test_a_tick_makes_at_most_six_driver_calls(name, inputs, per_tick, once):
    fake, rig = make_rig(name, inputs)
    if rig.timing == "hwtsp":
        rig.start_sample_clock(0.002)
    n0 = len(fake.log)
    for _ in range(20):
        if rig.timing == "hwtsp":
            rig.wait_for_sample()
        rig.read()
        rig.write(np.zeros(8, dtype=np.int64), True, False)
    calls = fake.calls()[n0:]
    print(f"{name} ({rig.timing}): {len(calls) / 20:g} driver calls per tick")
    assert len(calls) == 20 * per_tick + once
    assert len(calls) / 20 <= 6


def test_hwtsp_clocks_ai_and_makes_counter_and_valves_follow_its_sample_clock_then_returns_to_on_demand():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    assert rig.timing == "hwtsp"
    rig.start_sample_clock(0.002)
    ai, ci, do = fake.task("ppam_pressure"), fake.task("ppam_encoder"), fake.task("ppam_valves_do")
    assert ai.timing == {"type": "sample_clock", "rate": 500.0, "source": "", "mode": "HW_TIMED_SINGLE_POINT"}
    for t in (ci, do):
        assert t.timing == {"type": "sample_clock", "rate": 500.0, "source": "/Dev1/ai/SampleClock",
                            "mode": "HW_TIMED_SINGLE_POINT"}
    assert fake.task("ppam_supply_vent").timing == {"type": "on_demand"}  # PFI lines stay static
    starts = [fake.by_handle[a["task"]].name for c, _, a in fake.log if c == "start_task"]
    assert starts[-3:] == ["ppam_encoder", "ppam_valves_do", "ppam_pressure"]  # followers before the clock
    rig.stop_sample_clock()
    assert all(t.timing == {"type": "on_demand"} for t in fake.tasks)
    assert all(t.started for t in fake.tasks)


def test_a_late_hardware_timed_read_is_a_missed_sample_and_the_next_one_is_read():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    rig.start_sample_clock(0.002)
    assert rig.wait_for_sample() is False
    fake.late_reads = 1
    assert rig.wait_for_sample() is True
    assert rig.missed_samples == 1 and rig.read().ai_volts.tolist() == [1.0, 1.0]


@pytest.mark.parametrize("map_name, inputs", [("modern_x_series", MODERN_INPUTS), ("thesis_at_mio_16e_10", THESIS_INPUTS)])
def test_a_short_run_through_the_card_reports_which_timing_paced_it(map_name, inputs):
    fake, rig = make_rig(map_name, inputs)
    cfg = build_config({"sensors": {"ideal": False}, "run": {"duration_s": 0.2}, "energy": {"start_s": 0.1}})
    rp = resolve(cfg)
    # no overrun trip: the software-paced double's deadlines are the host's (the policy's own tests
    # drive a clock, test_rt_loop); the two late samples below must be counted, not trip the run
    io = RigIO(rig, Interlock(InterlockLimits(overrun_trip=None)), _nominal(rig))
    fake.late_reads = 2 if rig.timing == "hwtsp" else 0
    outcome = run_experiment(io, Controller(rp.controller), rp, 100, on_chunk=lambda *a: None)
    loop = outcome.timing.summary()
    assert outcome.end == "completed" and outcome.ticks == 100, outcome.error
    assert loop["timing"] == rig.timing == {"modern_x_series": "hwtsp", "thesis_at_mio_16e_10": "software"}[map_name]
    if rig.timing == "hwtsp":
        assert loop["missed"] == 2  # the two samples the driver reported late
        assert all(t.timing == {"type": "on_demand"} for t in fake.tasks)  # back to on-demand after the run


def test_a_driver_error_mid_run_fails_the_run_in_one_line_and_leaves_the_rig_safe():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    cfg = build_config({"sensors": {"ideal": False}, "run": {"duration_s": 0.2}, "energy": {"start_s": 0.1}})
    rp = resolve(cfg)
    io = RigIO(rig, Interlock(), _nominal(rig))
    fake.fail["read_counter_scalar_f64"] = nidaqmx.errors.DaqError(
        "The specified resource is reserved.\n\nTask Name: ppam_encoder\n\nStatus Code: -50103", -50103)
    outcome = run_experiment(io, Controller(rp.controller), rp, 100, on_chunk=lambda *a: None)
    assert outcome.end == "failed" and outcome.ticks == 0
    assert outcome.error == "NidaqError: nidaq encoder Dev1/ctr0: The specified resource is reserved. (DAQmx -50103)"
    assert io.interlock.trip_record.reason == "loop_error"
    assert fake.task("ppam_valves_do").writes[-1] == [bool(x) for x in SAFE_SIGNALS]
    assert fake.task("ppam_supply_vent").writes[-1] == [False, True]  # supply closed, vent open
    assert all(t.timing == {"type": "on_demand"} for t in fake.tasks)


def _nominal(rig):
    from hardware.calibration import nominal_calibration

    return nominal_calibration(rig.map)


def _daq_error(message, code=-200220):
    return nidaqmx.errors.DaqError(f"{message}\n\nDevice Specified: Dev1\n\nTask Name: ppam_estop", code)


def test_a_channel_failing_after_the_valve_task_exists_is_one_line_naming_it_and_releases_everything():
    fake = FakeNidaqmx()
    fake.fail["create_di_chan"] = _daq_error("Device identifier is invalid.")
    with pytest.raises(NidaqError) as info:
        NidaqRig(load_channel_map("modern_x_series"), nidaqmx_module=fake)
    msg = str(info.value)
    assert "\n" not in msg and "Dev1/port1/line2 (e-stop)" in msg and "Device identifier is invalid." in msg
    assert "-200220" in msg
    assert fake.tasks and all(t.closed for t in fake.tasks)


def test_without_nis_driver_the_rig_says_it_needs_ni_daqmx():
    fake = FakeNidaqmx()
    fake.fail["create_task"] = nidaqmx.errors.DaqNotFoundError("Could not find an installation of NI-DAQmx.")
    with pytest.raises(NidaqUnavailable, match="needs NI-DAQmx"):
        NidaqRig(load_channel_map(), nidaqmx_module=fake)
    with pytest.raises(NidaqUnavailable, match="needs NI-DAQmx"):  # the real package, no driver here
        NidaqRig(load_channel_map(), nidaqmx_module=nidaqmx)


def test_a_driver_error_during_a_tick_is_one_line_naming_the_channels():
    fake, rig = make_rig()
    fake.fail["read_counter_scalar_f64"] = nidaqmx.errors.DaqError(
        "Onboard device memory overflow.\n\nTask Name: ppam_encoder", -200361)
    with pytest.raises(NidaqError, match=r"^nidaq encoder Dev1/ctr0: Onboard device memory overflow\. \(DAQmx -200361\)$"):
        rig.read()


def test_channel_map_errors_name_the_key():
    text = load_channel_map.__globals__["MAPS_DIR"].joinpath("thesis_at_mio_16e_10.toml").read_text()
    with pytest.raises(ConfigError, match="m2_exhaust_b"):
        parse_channel_map(text.replace("m2_exhaust_b = ", "m2_exhaust_c = "))
    with pytest.raises(ConfigError, match="timing"):
        parse_channel_map(text.replace('timing = "software"', 'timing = "hardware"'))


def _device_rig():
    """The rig on the device PPAM_NIDAQ_MAP names (default the modern map on Dev1), or a skip
    saying why there is none."""
    cm = load_channel_map(os.environ.get("PPAM_NIDAQ_MAP", "modern_x_series"))
    try:
        import nidaqmx.system

        names = nidaqmx.system.System.local().devices.device_names
    except nidaqmx.errors.Error as exc:
        pytest.skip(f"no NI-DAQmx driver: {str(exc).splitlines()[0]}")
    if cm.device not in names:
        pytest.skip(f"no device {cm.device} (NI-DAQmx sees {names or 'none'}): create one in NI MAX or set PPAM_NIDAQ_MAP")
    return NidaqRig(cm)


@pytest.mark.nidaq
def test_real_or_ni_simulated_device_opens_reads_and_closes_safe():
    """Needs NI-DAQmx with a device (a simulated PCIe-6321 from NI MAX will do)."""
    rig = _device_rig()
    try:
        r = rig.read()
        assert r.ai_volts.shape == (2,)
        rig.write(np.zeros(8, dtype=np.int64), True, False)
        if rig.timing == "hwtsp":
            rig.start_sample_clock(0.002)
            for _ in range(10):
                rig.wait_for_sample()
                rig.read()
            rig.stop_sample_clock()
    finally:
        rig.close()
