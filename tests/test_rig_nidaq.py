"""NidaqRig through NI's real `nidaqmx` package with its C layer replaced by a recorder (TEST
DOUBLE, tests/doubles/fake_nidaqmx.py) that models a PCIe-6321 (or the AT-MIO-16E-10's limits
for the thesis's map). The same rig against a real or NI-simulated device:
tests/test_nidaq_device.py (`pytest -m nidaq`)."""

import inspect
import re
import threading
import time

import nidaqmx
import nidaqmx.errors
import numpy as np
import pytest
from doubles.fake_nidaqmx import DO_TRISTATE_ATTR, FakeNidaqmx, RecordingInterpreter
from nidaqmx._base_interpreter import BaseInterpreter
from nidaqmx.constants import CountDirection, EncoderType, LineGrouping, TerminalConfiguration

from hardware.channel_map import load_channel_map, parse_channel_map
from hardware.interlock import Interlock, InterlockLimits
from hardware.nidaq_rig import NidaqError, NidaqRig, NidaqUnavailable
from hardware.rig import CardWatchdogExpired
from hardware.rig_io import RigIO
from ppam_core.config import ConfigError, build_config
from ppam_core.controller import Controller
from ppam_core.params import resolve
from ppam_core.signals import SAFE_SIGNALS
from server.control.latch import load_latch
from server.control.programs import run_experiment
from server.control.rig_service import RigService
from server.runs.storage import RunStore

CI_COUNT_EDGES_DIR_TERM = 0x21E1  # DAQmx_CI_CountEdges_DirTerm
THESIS_INPUTS = {"Dev1/ai6": 1.6, "Dev1/ai7": 1.7, "Dev1/ctr0": 12}
MODERN_INPUTS = {"Dev1/ai0": 1.0, "Dev1/ai1": 1.0, "Dev1/ctr0": 3.0, "Dev1/port1/line2": True}


PRODUCT = {"thesis_at_mio_16e_10": "AT-MIO-16E-10", "modern_x_series": "PCIe-6321"}


def make_rig(name="thesis_at_mio_16e_10", inputs=THESIS_INPUTS, cm=None):
    fake = FakeNidaqmx(PRODUCT[name])
    fake.inputs.update(inputs)
    return fake, NidaqRig(cm or load_channel_map(name), nidaqmx_module=fake)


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
    # the wait for the sample clock, AI, counter, e-stop DI, DO; supply/vent once, when they change
    ("modern_x_series", MODERN_INPUTS, 5, 1),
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
    assert all(t.started for t in fake.tasks if t.watchdog is None)  # the watchdog timer runs only with a program




@pytest.mark.parametrize("map_name, inputs", [("modern_x_series", MODERN_INPUTS), ("thesis_at_mio_16e_10", THESIS_INPUTS)])
def test_a_short_run_through_the_card_reports_which_timing_paced_it(map_name, inputs):
    fake, rig = make_rig(map_name, inputs)
    cfg = build_config({"sensors": {"ideal": False}, "run": {"duration_s": 0.2}, "energy": {"start_s": 0.1}})
    rp = resolve(cfg)
    # no overrun trip: the software-paced double's deadlines are the host's (the policy's own tests
    # drive a clock, test_rt_loop); the two late samples below must be counted, not trip the run
    io = RigIO(rig, Interlock(InterlockLimits(overrun_trip=None)), _nominal(rig))
    if rig.timing == "hwtsp":
        fake.late["ppam_pressure"] = 2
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
    fake = FakeNidaqmx("PCIe-6321")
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


# -- late samples, as NI documents them ----------------------------------------------------------------
def test_starting_the_clock_has_the_wait_and_the_counter_report_every_missed_clock_from_the_first_tick():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    rig.start_sample_clock(0.002)
    ai, ci = fake.task("ppam_pressure"), fake.task("ppam_encoder")
    assert (ai.report_missed, ai.late_to_warnings, ai.warmup) == (True, True, 0)
    assert (ci.report_missed, ci.warmup) == (True, 0)


def test_wait_for_sample_is_the_c_wait_on_the_ai_task_and_returns_its_is_late():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    rig.start_sample_clock(0.002)
    assert rig.wait_for_sample() is False
    fake.late["ppam_pressure"] = 1
    assert rig.wait_for_sample() is True
    assert rig.wait_for_sample() is False
    waits = [a for c, _, a in fake.log if c == "DAQmxWaitForNextSampleClock"]
    assert len(waits) == 3 and {a[0] for a in waits} == {ai_handle(fake)}
    assert rig.missed_samples == 1 and rig.read().ai_volts.tolist() == [1.0, 1.0]


def ai_handle(fake):
    return fake.task("ppam_pressure").handle


def _run(fake, rig, limits=None, duration_s=0.2):
    cfg = build_config({"sensors": {"ideal": False}, "run": {"duration_s": duration_s}, "energy": {"start_s": 0.1}})
    rp = resolve(cfg)
    io = RigIO(rig, Interlock(limits or InterlockLimits(overrun_trip=None)), _nominal(rig))
    return run_experiment(io, Controller(rp.controller), rp, int(round(duration_s / 0.002)), on_chunk=lambda *a: None), io


@pytest.mark.parametrize("task, code", [
    ("ppam_pressure", None),  # the wait's missed clock, as a warning
    ("ppam_pressure", -209802), ("ppam_pressure", -209803), ("ppam_pressure", -201027),
    ("ppam_encoder", None), ("ppam_encoder", -200843), ("ppam_encoder", -201027),
    ("ppam_valves_do", None),  # -209801: the write came after its clock
])
def test_a_late_sample_on_any_clocked_task_counts_as_missed_and_the_run_completes(task, code):
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    fake.late[task] = 2
    if code is not None:
        fake.late_code[task] = code
    outcome, _ = _run(fake, rig)
    assert outcome.end == "completed" and outcome.ticks == 100, outcome.error
    assert outcome.timing.summary()["missed"] == 2
    assert fake.late[task] == 0


def test_a_late_valve_write_on_the_last_tick_counts_in_loop_missed():
    """No wait follows the last tick to report its late write: the loop asks the card after it."""
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    write, writes = rig.write, []

    def write_late_the_last(signals, supply, vent):
        writes.append(1)
        if len(writes) == 100:  # the run's last tick (100 ticks)
            fake.late["ppam_valves_do"] = 1
        write(signals, supply, vent)

    rig.write = write_late_the_last
    outcome, _ = _run(fake, rig)
    assert outcome.end == "completed" and outcome.ticks == 100 and fake.late["ppam_valves_do"] == 0
    assert outcome.timing.missed.nonzero()[0].tolist() == [99]
    assert outcome.loop["missed"] == 1


def test_the_loop_summary_counts_the_cards_driver_calls_per_tick():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    before = len(fake.calls())
    outcome, _ = _run(fake, rig)
    io_calls = [c for c in fake.calls()[before:] if c.startswith(("read_", "write_", "DAQmxWaitForNextSampleClock"))]
    # per tick: the wait, the pressures, the encoder, the e-stop input, the valves (and the clock's start and stop)
    assert outcome.loop["driver_calls_per_tick"] == len(io_calls) / outcome.ticks
    assert 5 <= outcome.loop["driver_calls_per_tick"] < 5.1
    assert outcome.loop["kernel_calls_per_tick"] == 2  # the compiled tick, the card's own exclusivity guard


def test_overrun_trip_late_ticks_in_the_window_trip_the_run_and_leave_the_rig_safe():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    fake.late["ppam_encoder"] = 50
    outcome, io = _run(fake, rig, InterlockLimits(overrun_trip=5))
    assert outcome.end == "tripped" and io.interlock.trip_record.reason == "overrun"
    assert outcome.timing.summary()["missed"] >= 5
    assert fake.line_levels([f"Dev1/port0/line{i}" for i in range(8)]) == [bool(x) for x in SAFE_SIGNALS]


# -- safe on every exit ----------------------------------------------------------------------------------
VALVE_LINES = [f"Dev1/port0/line{i}" for i in range(8)]
OPEN_PATTERN = np.array([1, 1, 0, 0, 1, 1, 0, 0])  # both muscles filling


def test_a_hardware_timed_valve_write_comes_out_at_the_next_clock_edge():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    rig.start_sample_clock(0.002)
    rig.wait_for_sample()
    rig.write(OPEN_PATTERN, True, False)
    assert fake.line_levels(VALVE_LINES) == [bool(x) for x in SAFE_SIGNALS]  # not yet
    rig.wait_for_sample()
    assert fake.line_levels(VALVE_LINES) == [bool(x) for x in OPEN_PATTERN]


def test_close_with_the_clock_running_leaves_the_lines_driving_the_safe_pattern():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    rig.start_sample_clock(0.002)
    rig.write(OPEN_PATTERN, True, False)
    rig.wait_for_sample()
    assert fake.line_levels(VALVE_LINES) == [bool(x) for x in OPEN_PATTERN]
    rig.close()
    assert fake.line_levels(VALVE_LINES) == [bool(x) for x in SAFE_SIGNALS]
    assert fake.line_levels(["Dev1/port1/line0", "Dev1/port1/line1"]) == [False, True]  # supply closed, vent open
    log = [(c, t) for c, t, _ in fake.log]
    stop = log.index(("stop_task", "ppam_valves_do"))
    safe_write = max(i for i, e in enumerate(log) if e == ("write_digital_lines", "ppam_valves_do"))
    read_back = log.index(("read_digital_lines", "ppam_valves_do"))
    assert stop < safe_write < read_back < log.index(("clear_task", "ppam_valves_do"))


def test_a_valve_line_that_does_not_read_back_safe_on_close_is_an_error_naming_it():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    fake.stuck["Dev1/port0/line2"] = False  # m1_exhaust_a's line held low
    with pytest.raises(NidaqError, match=r"did not read back safe: Dev1/port0/line2 \(m1_exhaust_a\)"):
        rig.close()
    assert all(t.closed for t in fake.tasks)


def test_the_valve_lines_are_set_to_keep_driving_after_their_task_is_cleared():
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS)
    for name in ("ppam_valves_do", "ppam_supply_vent"):
        assert all(c.attributes[DO_TRISTATE_ATTR] is False for c in fake.task(name).channels)


def test_an_active_low_line_is_low_when_its_valve_is_open():
    cm = load_channel_map("pcie6321_scb68a")
    fake, rig = make_rig("modern_x_series", MODERN_INPUTS, cm=cm)
    # safe: inlets closed (low), exhausts open (active low: low), supply closed (low), vent open (low)
    assert fake.line_levels(VALVE_LINES) == [False] * 8
    assert fake.line_levels(["Dev1/port1/line0", "Dev1/port1/line1"]) == [False, False]
    rig.write(np.array([1, 0, 0, 0, 0, 0, 1, 1]), True, False)
    assert fake.line_levels(VALVE_LINES) == [True, False, True, True, False, False, False, False]
    assert fake.line_levels(["Dev1/port1/line0", "Dev1/port1/line1"]) == [True, True]
    rig.close()
    assert fake.line_levels(VALVE_LINES) == [False] * 8


# -- the double refuses what the card refuses -------------------------------------------------------------
def _modern(**changes):
    text = load_channel_map.__globals__["MAPS_DIR"].joinpath("modern_x_series.toml").read_text()
    for old, new in changes.items():
        assert old in text, old
        text = text.replace(old, new)
    return parse_channel_map(text)


@pytest.mark.parametrize("changes, named", [
    ({'channel = "ai0"': 'channel = "ai99"'}, "Dev1/ai99"),
    ({'device = "Dev1"': 'device = "Dev9"'}, "Dev9/ai0"),
    ({"range_min_v = 0.0\nrange_max_v = 10.0": "range_min_v = -100.0\nrange_max_v = 100.0"}, "100.0 V"),
    ({'counter = "ctr0"': 'counter = "ctr7"'}, "Dev1/ctr7"),
    ({'line = "port1/line2"': 'line = "port3/line0"'}, "Dev1/port3/line0"),
    ({'"port0/line7"': '"port0/line8"'}, "Dev1/port0/line8"),  # a PCIe-6321's port0 has 8 lines
])
def test_the_double_refuses_a_channel_or_range_the_pcie_6321_does_not_have_naming_it(changes, named):
    with pytest.raises(NidaqError, match=re.escape(named)):
        NidaqRig(_modern(**changes), nidaqmx_module=FakeNidaqmx("PCIe-6321"))


def test_a_pcie_6323_has_32_lines_on_port0():
    NidaqRig(_modern(**{'"port0/line7"': '"port0/line31"'}), nidaqmx_module=FakeNidaqmx("PCIe-6323")).close()


@pytest.mark.parametrize("changes, named", [
    ({'"port0/line7"': '"port1/line7"'}, "Dev1/port1/line7"),  # X-series: only port0 is hardware-timed
    ({'timing = "hwtsp"': 'timing = "hwtsp"\nsample_clock = "/Dev1/NoSuchClock"'}, "/Dev1/NoSuchClock"),
])
def test_the_double_refuses_hardware_timing_the_x_series_cannot_do_naming_the_line_or_clock(changes, named):
    fake = FakeNidaqmx("PCIe-6321")
    fake.inputs.update(MODERN_INPUTS)
    rig = NidaqRig(_modern(**changes), nidaqmx_module=fake)  # on demand: fine
    with pytest.raises(NidaqError, match=re.escape(named)):
        rig.start_sample_clock(0.002)
    rig.close(quiet=True)


def test_on_e_series_limits_the_counter_and_the_dio_lines_cannot_follow_a_sample_clock():
    text = load_channel_map.__globals__["MAPS_DIR"].joinpath("thesis_at_mio_16e_10.toml").read_text()
    fake = FakeNidaqmx("AT-MIO-16E-10")
    fake.inputs.update(THESIS_INPUTS)
    rig = NidaqRig(parse_channel_map(text.replace('timing = "software"', 'timing = "hwtsp"')), nidaqmx_module=fake)
    with pytest.raises(NidaqError, match=r"Dev1/(ctr0|port0/line0)"):
        rig.start_sample_clock(0.002)
    rig.close(quiet=True)
    with pytest.raises(NidaqError, match="Dev1/ai16"):  # 16 inputs
        NidaqRig(parse_channel_map(text.replace('"ai7"', '"ai16"')), nidaqmx_module=FakeNidaqmx("AT-MIO-16E-10"))


def test_chan_per_line_makes_one_channel_per_line_as_the_driver_does():
    task = FakeNidaqmx().Task("ppam_lines")
    task.do_channels.add_do_chan("Dev1/port0/line0:1", line_grouping=LineGrouping.CHAN_PER_LINE)
    task.do_channels.add_do_chan("Dev1/port0/line2:4", line_grouping=LineGrouping.CHAN_FOR_ALL_LINES)
    assert task.number_of_channels == 3


def test_a_c_function_the_double_does_not_model_fails_loudly():
    task = FakeNidaqmx().Task("ppam_strict")
    with pytest.raises(AssertionError, match="does not model"):
        task.is_task_done()


# -- the card's own watchdog timer ------------------------------------------------------------------------
SUPPLY_VENT_LINES = ["Dev1/port1/line0", "Dev1/port1/line1"]
SCB68A_INPUTS = {"Dev1/ai0": 1.0, "Dev1/ai1": 1.0, "Dev1/ctr0": 3.0, "Dev1/port1/line2": True}
SAFE_LEVELS = [bool(x) for x in SAFE_SIGNALS] + [False, True]  # + supply closed, vent open (active high lines)


def _watchdog_map(timeout_s: float, name: str = "modern_x_series"):
    text = load_channel_map.__globals__["MAPS_DIR"].joinpath(f"{name}.toml").read_text()
    assert "card_watchdog_s = 0.5" in text
    return parse_channel_map(text.replace("card_watchdog_s = 0.5", f"card_watchdog_s = {timeout_s}"))


# The timer and the rig run on real time here, so the timeout has a margin over how long a loaded
# host deschedules the test's loop (0.65 s seen under `make check` with a core busy), and the
# stalls that must meet it go well past it.
WATCHDOG_S = 1.0
STALL_S = 1.3


def _unreset_for_s(message: str) -> float:
    """The gap an expiry's message reports, checked against the timeout it names."""
    m = re.search(r"did not reset it for (\d+\.\d+) s \(its timeout is (\d+(\.\d+)?) s\)", message)
    assert m is not None and float(m.group(2)) == WATCHDOG_S, message
    return float(m.group(1))


def test_the_cards_watchdog_timer_holds_every_output_at_its_safe_level_once_expired():
    fake = FakeNidaqmx("PCIe-6321")
    fake.inputs.update(SCB68A_INPUTS)
    rig = NidaqRig(load_channel_map("pcie6321_scb68a"), nidaqmx_module=fake)
    wd = fake.watchdog()
    assert wd.timeout_s == 0.5 and not fake.task("ppam_watchdog").started  # armed only while a program runs
    # inlets and supply closed (high = energised = open), exhausts and vent open (active low: line low)
    assert wd.states == {**{f"Dev1/port0/line{i}": False for i in range(8)},
                         "Dev1/port1/line0": False, "Dev1/port1/line1": False}
    rig.close()
    assert fake.task("ppam_watchdog").closed


def test_a_loop_that_stops_writing_leaves_the_card_to_vent_the_rig_by_itself_and_the_next_write_trips():
    fake = FakeNidaqmx("PCIe-6321")
    fake.inputs.update(MODERN_INPUTS)
    rig = NidaqRig(_watchdog_map(WATCHDOG_S), nidaqmx_module=fake)
    rig.arm_card_watchdog()
    rig.write(OPEN_PATTERN, True, False)
    assert fake.line_levels(VALVE_LINES + SUPPLY_VENT_LINES) == [bool(x) for x in OPEN_PATTERN] + [True, False]
    time.sleep(STALL_S)  # the loop frozen: nothing of the rig's runs, the card's timer does
    assert fake.line_levels(VALVE_LINES + SUPPLY_VENT_LINES) == SAFE_LEVELS
    with pytest.raises(CardWatchdogExpired) as expired:
        rig.write(OPEN_PATTERN, True, False)
    assert _unreset_for_s(str(expired.value)) >= STALL_S
    assert fake.line_levels(VALVE_LINES + SUPPLY_VENT_LINES) == SAFE_LEVELS  # the card ignores writes meanwhile
    rig.disarm_card_watchdog()  # reported once: disarming clears the expiration without raising again
    assert not fake.watchdog().expired and not fake.task("ppam_watchdog").started
    rig.write(OPEN_PATTERN, True, False)  # the lines obey the rig again
    assert fake.line_levels(VALVE_LINES) == [bool(x) for x in OPEN_PATTERN]
    rig.close()
    assert fake.line_levels(VALVE_LINES + SUPPLY_VENT_LINES) == SAFE_LEVELS


def test_the_loops_writes_reset_the_cards_watchdog_so_a_healthy_run_never_meets_it():
    fake = FakeNidaqmx("PCIe-6321")
    fake.inputs.update(MODERN_INPUTS)
    rig = NidaqRig(_watchdog_map(WATCHDOG_S), nidaqmx_module=fake)
    read = rig.read

    def read_at_the_cards_pace():  # the double's clock edges do not wait: a tick takes 2 ms here
        time.sleep(0.002)
        return read()

    rig.read = read_at_the_cards_pace
    outcome, _ = _run(fake, rig, duration_s=2.2)  # 1100 ticks: more than twice the timer's timeout
    assert outcome.end == "completed" and outcome.ticks == 1100, outcome.error
    calls = fake.calls()
    resets = calls.count("control_watchdog_task")
    # The rig resets at most every tenth of the timeout, so 11 resets span a whole timeout: the
    # timer was armed that long and never expired. And not every tick: far fewer resets than ticks.
    assert 11 <= resets < outcome.ticks // 4 and fake.watchdog().expirations == 0
    starts = [i for i, (c, t, _) in enumerate(fake.log) if c in ("start_task", "stop_task") and t == "ppam_watchdog"]
    first_wait = calls.index("DAQmxWaitForNextSampleClock")
    last_write = max(i for i, (c, t, _) in enumerate(fake.log) if c == "write_digital_lines" and t == "ppam_valves_do")
    assert len(starts) == 2 and starts[0] < first_wait and starts[1] > last_write  # armed around the program
    assert outcome.loop["driver_calls_per_tick"] < 5.2


def test_a_program_stalled_past_the_cards_watchdog_finds_the_rig_vented_and_ends_failed_card_watchdog():
    fake = FakeNidaqmx("PCIe-6321")
    fake.inputs.update(MODERN_INPUTS)
    rig = NidaqRig(_watchdog_map(WATCHDOG_S), nidaqmx_module=fake)
    read, seen = rig.read, []

    def stall_at_tick_50():
        r = read()
        if fake.calls().count("read_counter_scalar_f64") == 50:
            time.sleep(STALL_S)  # the process frozen; no software watchdog runs in this test
            seen.append(fake.line_levels(VALVE_LINES + SUPPLY_VENT_LINES))
        return r

    rig.read = stall_at_tick_50
    outcome, io = _run(fake, rig)
    assert seen == [SAFE_LEVELS]  # the card vented the rig by itself during the stall
    assert outcome.end == "failed" and outcome.ticks == 49
    assert outcome.error.startswith("CardWatchdogExpired: the card's watchdog timer expired")
    assert io.interlock.trip_record.reason == "card_watchdog"
    assert not fake.watchdog().expired and not fake.task("ppam_watchdog").started  # cleared and disarmed
    assert fake.line_levels(VALVE_LINES + SUPPLY_VENT_LINES) == SAFE_LEVELS
    rig.close()


def test_the_card_watchdog_needs_digital_outputs_and_a_device_that_has_one():
    thesis = load_channel_map.__globals__["MAPS_DIR"].joinpath("thesis_at_mio_16e_10.toml").read_text()
    with pytest.raises(ConfigError, match=r"card_watchdog_s: .*analog: m2_exhaust_b \(ao0\)"):
        parse_channel_map(thesis.replace('timing = "software"', 'timing = "software"\ncard_watchdog_s = 0.5'))
    with pytest.raises(ConfigError, match="card_watchdog_s"):
        _watchdog_map(timeout_s=0.1)  # shorter than the loop's own watchdog may be (0.2 s at 10 ms)
    digital = thesis.replace('timing = "software"', 'timing = "software"\ncard_watchdog_s = 0.5')
    digital = re.sub(r'm2_exhaust_b = \{[^}]*\}', 'm2_exhaust_b = { kind = "do", line = "port0/line6" }', digital)
    fake = FakeNidaqmx("AT-MIO-16E-10")
    with pytest.raises(NidaqError, match=r"card watchdog timer: .*the AT-MIO-16E-10 has no watchdog timer"):
        NidaqRig(parse_channel_map(digital), nidaqmx_module=fake)
    assert all(t.closed for t in fake.tasks)


def _until(condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.01)


def test_an_idle_service_whose_loop_stalls_past_the_cards_watchdog_is_tripped_card_watchdog_latched_and_resets(tmp_path):
    fake = FakeNidaqmx("PCIe-6321")
    fake.inputs.update(MODERN_INPUTS)
    cm = _watchdog_map(WATCHDOG_S)
    rig = NidaqRig(cm, nidaqmx_module=fake)
    read, stall = rig.read, threading.Event()

    def read_stalling_once_when_asked():
        if stall.is_set():
            stall.clear()
            time.sleep(STALL_S)
        return read()

    rig.read = read_stalling_once_when_asked
    svc = RigService(rig, tmp_path, channel_map=cm).start()
    try:
        _until(lambda: fake.task("ppam_watchdog").started)  # the idle monitor runs with the card's timer armed
        stall.set()
        _until(lambda: svc.state == "tripped")
        trip = svc.interlock.trip_record
        assert trip.reason == "card_watchdog" and _unreset_for_s(trip.detail["error"]) >= STALL_S
        assert fake.watchdog().expirations == 1
        assert fake.line_levels(VALVE_LINES + SUPPLY_VENT_LINES) == SAFE_LEVELS
        store = RunStore(tmp_path / "runs.sqlite")
        _until(lambda: [e.detail["reason"] for e in store.events(None) if e.kind == "trip"] == ["card_watchdog"])
        _until(lambda: (load_latch(tmp_path) or {}).get("reason") == "card_watchdog")
        svc.reset()
        assert svc.state == "idle"
        _until(lambda: fake.task("ppam_watchdog").started and not fake.watchdog().expired)  # armed again
        time.sleep(1.5 * WATCHDOG_S)
        assert svc.state == "idle" and fake.watchdog().expirations == 1  # a healthy idle monitor keeps resetting it
    finally:
        svc.shutdown()
