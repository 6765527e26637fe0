"""TEST DOUBLE — no NI driver and no card on this machine.

NI's real `nidaqmx` package with only its bottom layer replaced: every Task (and every
nidaqmx.system Device, PhysicalChannel and System) is created with a `RecordingInterpreter` in
place of nidaqmx's LibraryInterpreter (the ctypes calls into the NI-DAQmx C library).
Everything above it is NI's own code — Task, the channel collections and channels (with
__slots__: a wrong attribute is an AttributeError), Timing, the stream readers and writers,
the enums of nidaqmx.constants, the errors — so a wrong method, keyword, attribute, enum or
array type fails here as it would on a rig. The C functions the rig calls beside nidaqmx
(hardware/daqmx_c.py) come from `FakeCLibrary`: real C function pointers (ctypes callbacks)
with NI's signatures from NIDAQmx.h, so an argument passed with the wrong C type arrives
wrong, as it would in the real library.

The recorder checks every C-layer call against its signature in
nidaqmx._base_interpreter.BaseInterpreter and logs it. It models one device of a product type
(`DEVICES`: PCIe-6321 and PCIe-6323 X-series, and the AT-MIO-16E-10's E-series limits for the
thesis's map) and refuses, naming the channel or setting, what that device refuses:
- a physical channel, line or terminal it does not have; an input range outside its ranges;
- sample-clock timing on lines that are static only (X-series: all but port0; E-series: all),
  a counter on a sample clock where the device has none for it, a clock source it cannot route;
- CHAN_PER_LINE makes one channel per line (`port0/line0:1` is two), as the driver does;
- a watchdog timer task on a device without a watchdog timer (E-series), or expiration states
  on lines it does not have.
Hardware-timed outputs change at the next clock edge (each wait for, or blocking read of, the
master AI task's sample clock is an edge); a task stopped before that edge never puts its
pending sample out. `outputs` is what the lines drive.

Lateness is injected per task (`late`: task name -> how many of its next clocked calls are
late; `late_code` overrides the status). What the driver then reports follows NI's header: the
wait reports it (isLate; a warning with Convert Late Errors To Warnings, else the error), a
read only with Report Missed Samples on (default off here: the header gives no default), a
write always (-209801); nothing during the task's first Number Of Warmup Iterations (100
unless set). Any C function the rig calls that is not modelled here fails the test loudly.

The card's watchdog timer (a watchdog timer task) runs on `clock` (time.monotonic unless a test
sets it): started and not reset within its timeout, it expires and every line with an
expiration state drives that state at once, and the card ignores writes to those lines (the
writes are logged, the lines do not move) until the expiration is cleared, as the X-series
manual describes.

The encoder's shaft is modelled by `turn_encoder`: its counter register moves with the shaft
(plus any miscount), and an angular-encoder channel created with its Z index enabled loads
the index value into the register when the shaft passes the index pulse, as the card does.
"""

from __future__ import annotations

import ctypes
import inspect
import itertools
import re
import time
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import nidaqmx
import nidaqmx.constants
import nidaqmx.errors
import nidaqmx.stream_readers
import nidaqmx.stream_writers
import nidaqmx.system
import nidaqmx.utils
from nidaqmx._base_interpreter import BaseInterpreter
from nidaqmx.constants import (
    AcquisitionType,
    Level,
    LineGrouping,
    SampleTimingType,
    TaskMode,
    TerminalConfiguration,
    WDTTaskAction,
)
from nidaqmx.utils import flatten_channel_string, unflatten_channel_string

# DAQmx attribute ids the recorder interprets (NIDAQmx.h; nidaqmx/task, nidaqmx/system)
TASK_NAME_ATTR = 0x1276
TASK_NUM_CHANS_ATTR = 0x2181
SAMP_TIMING_TYPE_ATTR = 0x1347
DO_TRISTATE_ATTR = 0x18F3
CI_COUNT_EDGES_TERM_ATTR = 0x18C7
CI_COUNT_EDGES_DIR_TERM_ATTR = 0x21E1
SYS_DEV_NAMES_ATTR = 0x193B
DEV_PRODUCT_TYPE_ATTR = 0x0631
DEV_AI_PHYSICAL_CHANS_ATTR = 0x231E
DEV_AO_PHYSICAL_CHANS_ATTR = 0x231F
DEV_CI_PHYSICAL_CHANS_ATTR = 0x2324
DEV_DI_LINES_ATTR = 0x2320
DEV_DO_LINES_ATTR = 0x2322
DEV_TERMINALS_ATTR = 0x2A40
DEV_AI_VOLTAGE_RNGS_ATTR = 0x2990
PHYS_DO_SAMP_CLK_SUPPORTED_ATTR = 0x29A8
PHYS_DI_SAMP_CLK_SUPPORTED_ATTR = 0x29A5
WATCHDOG_HAS_EXPIRED_ATTR = 0x21A8

# DAQmx status codes (NIDAQmx.h)
INVALID_TASK = -200088
PHYSICAL_CHAN_DOES_NOT_EXIST = -200170
INVALID_TERM = -200254
AI_MAX_TOO_LARGE = -200579
AI_MIN_TOO_SMALL = -200578
MIN_NOT_LESS_THAN_MAX = -200082
INVALID_ATTRIBUTE_VALUE = -200077
ROUTE_NOT_SUPPORTED_BY_HW = -200368
TIMING_SRC_DOES_NOT_EXIST = -200738
RUNNING_CHANNEL_CHANGE = -200479
RUNNING_TIMING_CHANGE = -200557
CANNOT_SET_PROPERTY_WHEN_HWTSP_RUNNING = -200994
NOT_RUNNING = -200474
READ_LATE = -209800
WRITE_LATE = -209801
WAIT_LATE = -209802
WATCHDOG_TIMEOUT_OUT_OF_RANGE = -200668
ATTRIBUTE_NOT_SUPPORTED = -200452
DEFAULT_WARMUP_ITERATIONS = 100  # DAQmx_RealTime_NumOfWarmupIters' default


@dataclass(frozen=True)
class DeviceModel:
    """What one NI product has, as far as the rig's channel maps touch it."""

    product_type: str
    ai: int
    ao: int
    counters: int
    port_lines: tuple[int, ...]  # lines per port: port0, port1, ...
    clocked_ports: tuple[int, ...]  # the ports whose lines can be hardware-timed
    ai_ranges_v: tuple[tuple[float, float], ...]
    pfi: int
    counter_hwtsp: bool  # a counter can sample on another task's sample clock
    watchdog: bool  # a watchdog timer for its digital lines (X-series: every DIO and PFI line)
    extra_terminals: tuple[str, ...] = ()

    def physical(self, device: str) -> dict[str, list[str]]:
        lines = [f"{device}/port{p}/line{i}" for p, n in enumerate(self.port_lines) for i in range(n)]
        return {"ai": [f"{device}/ai{i}" for i in range(self.ai)], "ao": [f"{device}/ao{i}" for i in range(self.ao)],
                "ci": [f"{device}/ctr{i}" for i in range(self.counters)], "do": lines, "di": lines}

    def terminals(self, device: str) -> list[str]:
        names = [f"PFI{i}" for i in range(self.pfi)] + ["ai/SampleClock", "ai/StartTrigger", "ao/SampleClock",
                                                         "20MHzTimebase", "100kHzTimebase", *self.extra_terminals]
        names += [f"Ctr{i}{s}" for i in range(self.counters) for s in ("Source", "Gate", "InternalOutput")]
        if self.clocked_ports:
            names += ["di/SampleClock", "do/SampleClock"]
        return [f"/{device}/{n}" for n in names]


X_SERIES_AI_RANGES_V = ((-10.0, 10.0), (-5.0, 5.0), (-1.0, 1.0), (-0.2, 0.2))
DEVICES = {
    "PCIe-6321": DeviceModel("PCIe-6321", ai=16, ao=2, counters=4, port_lines=(8, 8, 8), clocked_ports=(0,),
                             ai_ranges_v=X_SERIES_AI_RANGES_V, pfi=16, counter_hwtsp=True, watchdog=True),
    "PCIe-6323": DeviceModel("PCIe-6323", ai=32, ao=4, counters=4, port_lines=(32, 8, 8), clocked_ports=(0,),
                             ai_ranges_v=X_SERIES_AI_RANGES_V, pfi=16, counter_hwtsp=True, watchdog=True),
    # E-series (DAQ-STC): static DIO only, two 24-bit counters that cannot follow an AI clock; the
    # counter's up/down input is DIO6, which the thesis's map names as the terminal P0.6
    "AT-MIO-16E-10": DeviceModel(
        "AT-MIO-16E-10", ai=16, ao=2, counters=2, port_lines=(8,), clocked_ports=(),
        ai_ranges_v=((-10.0, 10.0), (-5.0, 5.0), (-2.5, 2.5), (-1.0, 1.0), (-0.5, 0.5), (-0.25, 0.25), (-0.1, 0.1),
                     (-0.05, 0.05), (0.0, 10.0), (0.0, 5.0), (0.0, 2.0), (0.0, 1.0), (0.0, 0.5), (0.0, 0.2), (0.0, 0.1)),
        pfi=10, counter_hwtsp=False, watchdog=False, extra_terminals=tuple(f"P0.{i}" for i in range(8))),
}


@dataclass
class ChannelRecord:
    kind: str  # ai | ci | do | di | ao
    method: str  # the C function that created it, e.g. create_ci_ang_encoder_chan
    physical: str
    options: dict[str, Any]
    name: str = ""  # the virtual channel name nidaqmx addresses it by
    attributes: dict[int, Any] = field(default_factory=dict)


@dataclass
class WatchdogTimer:
    """A watchdog timer task's state on the card."""

    timeout_s: float
    states: dict[str, bool | None] = field(default_factory=dict)  # line -> its level once expired (None: tristate)
    reset_at_s: float = 0.0
    expired: bool = False
    expirations: int = 0


@dataclass
class TaskRecord:
    handle: int
    name: str
    channels: list[ChannelRecord] = field(default_factory=list)
    started: bool = False
    closed: bool = False
    timing: dict[str, Any] = field(default_factory=lambda: {"type": "on_demand"})
    writes: list[list] = field(default_factory=list)  # every sample written, as asked
    pending: list | None = None  # a hardware-timed sample waiting for the next clock edge
    report_missed: bool = False
    late_to_warnings: bool = False
    warmup: int = DEFAULT_WARMUP_ITERATIONS
    iterations: int = 0  # clocked waits, reads or writes since the task started
    late_edge: int = -1  # the clock edge of its last late call
    watchdog: WatchdogTimer | None = None  # a watchdog timer task

    @property
    def clocked(self) -> bool:
        return self.started and self.timing.get("mode") == "HW_TIMED_SINGLE_POINT"


def _signature(name: str) -> inspect.Signature:
    return inspect.signature(getattr(BaseInterpreter, name))


def _error(message: str, code: int, task: str | None = None) -> nidaqmx.errors.DaqError:
    return nidaqmx.errors.DaqError(message + (f"\n\nTask Name: {task}" if task else ""), code)


class RecordingInterpreter:
    """Stands in for nidaqmx's LibraryInterpreter (one per FakeNidaqmx, shared by its tasks)."""

    def __init__(self, module: FakeNidaqmx):
        self._m = module
        self._handles = itertools.count(1)
        self._waited = False  # the master's next edge was already waited for
        self._last_created = ""
        self._edges = 0

    # -- every other C function fails the test: the recorder must model what the rig calls --------
    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or not callable(getattr(BaseInterpreter, name, None)):
            raise AttributeError(f"DAQmx has no C function '{name}'")
        raise AssertionError(f"recorder: the rig called the C function '{name}', which the double does not model")

    def _record(self, name: str, bound: inspect.BoundArguments) -> TaskRecord | None:
        args = {k: v for k, v in bound.arguments.items() if k != "self"}
        self._m.expire_due()
        rec = self._m.by_handle.get(args.get("task"))
        self._m.log.append((name, rec.name if rec else None, args))
        fail = self._m.fail.pop(name, None)
        if fail is not None:
            raise fail
        if rec is not None and rec.closed:
            raise _error("Task specified is invalid or does not exist.", INVALID_TASK, rec.name)
        return rec

    def _checked(self, name: str, *args: Any) -> tuple[TaskRecord | None, dict]:
        bound = _signature(name).bind(self, *args)
        return self._record(name, bound), {k: v for k, v in bound.arguments.items() if k not in ("self", "task")}

    # -- tasks ---------------------------------------------------------------------------------------
    def create_task(self, session_name):
        self._checked("create_task", session_name)
        handle = next(self._handles)
        rec = TaskRecord(handle, session_name)
        self._m.by_handle[handle] = rec
        self._m.tasks.append(rec)
        return handle, True

    def _verify(self, rec: TaskRecord) -> None:
        """What the driver checks when a task is verified or started: its timing on this device."""
        dev, device = self._m.device, self._m.device_name
        if rec.timing["type"] != "sample_clock":
            return
        source = rec.timing["source"]
        if source and source not in dev.terminals(device):
            raise _error(f"Source terminal to be routed could not be found on the device.\n\nSource Device: {device}\n\n"
                         f"Source Terminal: {source}", TIMING_SRC_DOES_NOT_EXIST, rec.name)
        for ch in rec.channels:
            if ch.kind in ("do", "di") and self._port(ch.physical) not in dev.clocked_ports:
                raise _error(f"Specified digital line cannot be hardware-timed: it supports static (on-demand) "
                             f"timing only.\n\nPhysical Channel: {ch.physical}", INVALID_ATTRIBUTE_VALUE, rec.name)
            if ch.kind == "ci" and rec.timing["mode"] == "HW_TIMED_SINGLE_POINT" and not dev.counter_hwtsp:
                raise _error(f"Requested sample timing is not supported by the counter.\n\nPhysical Channel: "
                             f"{ch.physical}", ROUTE_NOT_SUPPORTED_BY_HW, rec.name)

    def start_task(self, task):
        rec, _ = self._checked("start_task", task)
        self._verify(rec)
        rec.started, rec.iterations, rec.pending = True, 0, None
        if rec.watchdog is not None:
            rec.watchdog.reset_at_s = self._m.clock()

    # -- the watchdog timer ----------------------------------------------------------------------------
    def create_watchdog_timer_task_ex(self, device_name, session_name, timeout):
        self._checked("create_watchdog_timer_task_ex", device_name, session_name, timeout)
        dev = self._device(device_name)
        if not dev.watchdog:
            raise _error(f"Specified property is not supported by the device: the {dev.product_type} has no watchdog "
                         f"timer.\n\nDevice: {device_name}", ATTRIBUTE_NOT_SUPPORTED, session_name)
        if not (timeout > 0 or timeout == -1):
            raise _error(f"Watchdog timer timeout is out of range and not a special value.\n\nValue: {timeout}",
                         WATCHDOG_TIMEOUT_OUT_OF_RANGE, session_name)
        handle = next(self._handles)
        rec = TaskRecord(handle, session_name, watchdog=WatchdogTimer(timeout))
        self._m.by_handle[handle] = rec
        self._m.tasks.append(rec)
        return handle, True

    def _watchdog(self, rec: TaskRecord) -> WatchdogTimer:
        if rec.watchdog is None:
            raise AssertionError(f"recorder: watchdog call on {rec.name}, which is not a watchdog timer task")
        return rec.watchdog

    def cfg_watchdog_do_expir_states(self, task, channel_names, expir_state_array):
        rec, _ = self._checked("cfg_watchdog_do_expir_states", task, channel_names, expir_state_array)
        wd = self._watchdog(rec)
        if rec.started:
            raise _error("Specified operation cannot be performed while the task is running.", RUNNING_CHANNEL_CHANGE,
                         rec.name)
        lines = self._expand(rec, "do", channel_names)
        if len(lines) != len(expir_state_array):
            raise _error(f"{len(expir_state_array)} expiration states for {len(lines)} lines", -200524, rec.name)
        levels = {Level.HIGH.value: True, Level.LOW.value: False, Level.TRISTATE.value: None}
        for line, state in zip(lines, expir_state_array, strict=True):
            if int(state) == Level.NO_CHANGE.value:
                wd.states.pop(line, None)
            elif int(state) in levels:
                wd.states[line] = levels[int(state)]
            else:
                raise _error(f"Invalid expiration state {state}.\n\nPhysical Channel: {line}", INVALID_ATTRIBUTE_VALUE,
                             rec.name)

    def control_watchdog_task(self, task, action):
        rec, _ = self._checked("control_watchdog_task", task, action)
        wd = self._watchdog(rec)
        self._running(rec)
        if action == WDTTaskAction.RESET_TIMER.value:
            if not wd.expired:
                wd.reset_at_s = self._m.clock()
        elif action == WDTTaskAction.CLEAR_EXPIRATION.value:
            wd.expired, wd.reset_at_s = False, self._m.clock()
        else:
            raise AssertionError(f"recorder: watchdog action {action} not modelled")

    def get_watchdog_attribute_bool(self, task, lines, attribute):
        rec, _ = self._checked("get_watchdog_attribute_bool", task, lines, attribute)
        if attribute != WATCHDOG_HAS_EXPIRED_ATTR:
            raise AssertionError(f"recorder: watchdog bool attribute {attribute:#x} not modelled")
        return self._watchdog(rec).expired

    def stop_task(self, task):
        rec, _ = self._checked("stop_task", task)
        rec.started, rec.pending = False, None  # a sample not yet clocked out never comes out

    def clear_task(self, task):
        rec, _ = self._checked("clear_task", task)
        rec.started, rec.closed, rec.pending = False, True, None

    def task_control(self, task, action):
        rec, _ = self._checked("task_control", task, action)
        if action != TaskMode.TASK_VERIFY.value:
            raise AssertionError(f"recorder: task_control action {action} not modelled")
        self._verify(rec)

    def get_task_attribute_string(self, task, attribute):
        rec, _ = self._checked("get_task_attribute_string", task, attribute)
        if attribute != TASK_NAME_ATTR:
            raise AssertionError(f"recorder: task string attribute {attribute:#x} not modelled")
        return rec.name

    def get_task_attribute_uint32(self, task, attribute):
        rec, _ = self._checked("get_task_attribute_uint32", task, attribute)
        if attribute != TASK_NUM_CHANS_ATTR:
            raise AssertionError(f"recorder: task uInt32 attribute {attribute:#x} not modelled")
        return len(rec.channels)

    # -- channels ------------------------------------------------------------------------------------
    @staticmethod
    def _port(line: str) -> int:
        return int(re.search(r"/port(\d+)", line).group(1))

    def _expand(self, rec: TaskRecord, kind: str, physical: str) -> list[str]:
        """The physical channels a channel string names (ranges, whole ports), each one the device
        has; an unknown one is the driver's error naming it."""
        have = self._m.device.physical(self._m.device_name)[kind]
        out = []
        for name in unflatten_channel_string(physical):
            names = [n for n in have if n.startswith(name + "/")] if re.search(r"/port\d+$", name) else [name]
            if not names or any(n not in have for n in names):
                raise _error(f"Physical channel specified does not exist on this device.\n\nPhysical Channel Name: "
                             f"{name}\n\nDevice: {self._m.device_name} ({self._m.device.product_type})",
                             PHYSICAL_CHAN_DOES_NOT_EXIST, rec.name)
            out += names
        return out

    def _channel(self, kind: str, name: str, *args: Any) -> None:
        rec, opts = self._checked(name, *args)
        if rec.started:
            raise _error("Specified operation cannot be performed while the task is running.", RUNNING_CHANNEL_CHANGE,
                         rec.name)
        physical = opts.get("physical_channel", opts.get("counter", opts.get("lines")))
        names = self._expand(rec, kind, physical)
        virtual = opts.get("name_to_assign_to_channel", opts.get("name_to_assign_to_lines")) or physical
        if kind in ("do", "di") and opts["line_grouping"] == LineGrouping.CHAN_PER_LINE.value:
            made = [ChannelRecord(kind, name, n, opts, n) for n in names]
        elif kind in ("do", "di"):
            made = [ChannelRecord(kind, name, flatten_channel_string(names), opts, virtual)]
        else:
            made = [ChannelRecord(kind, name, n, opts, n if len(names) > 1 else virtual) for n in names]
        rec.channels += made
        self._last_created = flatten_channel_string([c.name for c in made])

    def internal_get_last_created_chan(self):
        self._checked("internal_get_last_created_chan")
        return self._last_created

    def create_ai_voltage_chan(self, task, physical_channel, name_to_assign_to_channel, terminal_config, min_val,
                               max_val, units, custom_scale_name):
        rec = self._m.by_handle.get(task)
        where = f"\n\nPhysical Channel: {physical_channel}"
        if min_val >= max_val:
            raise _error(f"Maximum must be greater than minimum.\n\nminimum: {min_val}\nmaximum: {max_val}{where}",
                         MIN_NOT_LESS_THAN_MAX, rec.name if rec else None)
        ranges = self._m.device.ai_ranges_v
        if not any(lo <= min_val and max_val <= hi for lo, hi in ranges):
            top, bottom = max(hi for _, hi in ranges), min(lo for lo, _ in ranges)
            code, text = ((AI_MAX_TOO_LARGE, f"Maximum {max_val} V is larger than the device's {top} V")
                          if max_val > top else (AI_MIN_TOO_SMALL, f"Minimum {min_val} V is smaller than the device's "
                                                                   f"{bottom} V"))
            raise _error(f"Requested input range is not supported: {text}.{where}", code, rec.name if rec else None)
        config = TerminalConfiguration(terminal_config)
        if config == TerminalConfiguration.DIFF and self._m.device.product_type.startswith("PCIe"):
            index = int(physical_channel.rsplit("ai", 1)[1])
            if index % 16 >= 8:
                raise _error(f"Differential input needs ai0-ai7 (or ai16-ai23): this one is the negative input of "
                             f"another pair.{where}", INVALID_ATTRIBUTE_VALUE, rec.name if rec else None)
        self._channel("ai", "create_ai_voltage_chan", task, physical_channel, name_to_assign_to_channel, terminal_config,
                      min_val, max_val, units, custom_scale_name)

    def create_ci_count_edges_chan(self, task, counter, name_to_assign_to_channel, edge, initial_count,
                                   count_direction):
        self._channel("ci", "create_ci_count_edges_chan", task, counter, name_to_assign_to_channel, edge, initial_count,
                      count_direction)

    def create_ci_ang_encoder_chan(self, task, counter, name_to_assign_to_channel, decoding_type, zidx_enable,
                                   zidx_val, zidx_phase, units, pulses_per_rev, initial_angle, custom_scale_name):
        self._channel("ci", "create_ci_ang_encoder_chan", task, counter, name_to_assign_to_channel, decoding_type,
                      zidx_enable, zidx_val, zidx_phase, units, pulses_per_rev, initial_angle, custom_scale_name)

    def create_do_chan(self, task, lines, name_to_assign_to_lines, line_grouping):
        self._channel("do", "create_do_chan", task, lines, name_to_assign_to_lines, line_grouping)

    def create_di_chan(self, task, lines, name_to_assign_to_lines, line_grouping):
        self._channel("di", "create_di_chan", task, lines, name_to_assign_to_lines, line_grouping)

    def create_ao_voltage_chan(self, task, physical_channel, name_to_assign_to_channel, min_val, max_val, units,
                               custom_scale_name):
        self._channel("ao", "create_ao_voltage_chan", task, physical_channel, name_to_assign_to_channel, min_val, max_val,
                      units, custom_scale_name)

    def _chans(self, rec: TaskRecord, channel: str) -> list[ChannelRecord]:
        names = set(unflatten_channel_string(channel))
        found = [c for c in rec.channels if c.name == channel or c.name in names]
        if not found:
            raise AssertionError(f"recorder: task {rec.name} has no channel {channel}")
        return found

    def set_chan_attribute_string(self, task, channel, attribute, value):
        rec, _ = self._checked("set_chan_attribute_string", task, channel, attribute, value)
        if attribute not in (CI_COUNT_EDGES_TERM_ATTR, CI_COUNT_EDGES_DIR_TERM_ATTR):
            raise AssertionError(f"recorder: channel string attribute {attribute:#x} not modelled")
        if value not in self._m.device.terminals(self._m.device_name):
            raise _error(f"Invalid terminal: the device has no terminal of this name.\n\nTerminal: {value}\n\n"
                         f"Channel Name: {channel}", INVALID_TERM, rec.name)
        for ch in self._chans(rec, channel):
            ch.attributes[attribute] = value

    def set_chan_attribute_bool(self, task, channel, attribute, value):
        rec, _ = self._checked("set_chan_attribute_bool", task, channel, attribute, value)
        if attribute != DO_TRISTATE_ATTR:
            raise AssertionError(f"recorder: channel bool attribute {attribute:#x} not modelled")
        for ch in self._chans(rec, channel):
            ch.attributes[attribute] = bool(value)

    # -- timing --------------------------------------------------------------------------------------
    def cfg_samp_clk_timing(self, task, rate, source, active_edge, sample_mode, samps_per_chan):
        rec, opts = self._checked("cfg_samp_clk_timing", task, rate, source, active_edge, sample_mode, samps_per_chan)
        if rec.started:
            raise _error("Specified property cannot be set while the task is running.", RUNNING_TIMING_CHANGE, rec.name)
        rec.timing = {"type": "sample_clock", "rate": rate, "source": source,
                      "mode": AcquisitionType(sample_mode).name}

    def set_timing_attribute_int32(self, task, attribute, value):
        rec, _ = self._checked("set_timing_attribute_int32", task, attribute, value)
        if attribute != SAMP_TIMING_TYPE_ATTR or value != SampleTimingType.ON_DEMAND.value:
            raise AssertionError(f"recorder: timing attribute {attribute:#x} = {value} not modelled")
        rec.timing = {"type": "on_demand"}

    # -- the clock and lateness ------------------------------------------------------------------------
    def _edge(self) -> None:
        """The master's sample clock ticks: every clocked output puts its pending sample out."""
        self._edges += 1
        for rec in self._m.tasks:
            if rec.clocked and rec.pending is not None:
                self._apply(rec, rec.pending)
                rec.pending = None

    def _late(self, rec: TaskRecord, warmup: bool = True) -> bool:
        """Whether this clocked call on rec missed its clock (injected: at most once per clock edge)
        and is reported: a wait or a read only after the task's warm-up iterations (before them
        the driver says nothing)."""
        rec.iterations += 1
        if not self._m.late.get(rec.name) or rec.late_edge == self._edges:
            return False
        self._m.late[rec.name] -= 1
        rec.late_edge = self._edges
        return not warmup or rec.iterations > rec.warmup

    def _late_read(self, rec: TaskRecord) -> None:
        if rec.clocked and self._late(rec) and rec.report_missed:
            code = self._m.late_code.get(rec.name, READ_LATE)
            if rec.late_to_warnings and code == READ_LATE:  # as nidaqmx reports a warning status
                warnings.warn(nidaqmx.errors.DaqWarning("Read did not complete before the next sample clock.",
                                                        abs(code)), stacklevel=3)
                return
            raise nidaqmx.errors.DaqReadError(f"Read did not complete before the arrival of the next sample clock."
                                              f"\n\nTask Name: {rec.name}", code, 0, rec.name)

    def _wait_for_next_sample_clock(self, rec: TaskRecord) -> tuple[int, bool]:
        """DAQmxWaitForNextSampleClock on rec: (status, isLate)."""
        if not rec.clocked:
            raise AssertionError(f"recorder: wait for the next sample clock on {rec.name}, which is not "
                                 "hardware-timed single point")
        self._edge()
        self._waited = True
        if not self._late(rec):
            return 0, False
        code = self._m.late_code.get(rec.name, WAIT_LATE)
        if code == WAIT_LATE and rec.late_to_warnings:
            return -WAIT_LATE, True
        return code, False

    # -- reads and writes ------------------------------------------------------------------------------
    def _running(self, rec: TaskRecord) -> None:
        if not rec.started:
            raise _error("The task is not running.", NOT_RUNNING, rec.name)

    def read_analog_f64(self, task, num_samps_per_chan, timeout, fill_mode, read_array):
        rec, _ = self._checked("read_analog_f64", task, num_samps_per_chan, timeout, fill_mode, read_array)
        self._running(rec)
        if rec.clocked:
            if not self._waited:  # without a wait it blocks until the next edge, and may be the late one
                self._edge()
                self._late_read(rec)
            self._waited = False
        for i, ch in enumerate(rec.channels):
            read_array[i] = float(self._m.inputs[ch.physical])
        return read_array, 1

    def read_counter_scalar_f64(self, task, timeout):
        rec, _ = self._checked("read_counter_scalar_f64", task, timeout)
        self._running(rec)
        self._late_read(rec)
        return float(self._m.inputs[rec.channels[0].physical])

    def read_digital_lines(self, task, num_samps_per_chan, timeout, fill_mode, read_array):
        rec, _ = self._checked("read_digital_lines", task, num_samps_per_chan, timeout, fill_mode, read_array)
        self._running(rec)
        source = self._m.outputs if rec.channels and rec.channels[0].kind == "do" else self._m.inputs
        for i, ch in enumerate(rec.channels):  # a DO task reads back the levels its lines drive
            read_array[i] = bool(source[ch.physical])
        return read_array, 1, 1

    def _apply(self, rec: TaskRecord, values: list) -> None:
        self._m.expire_due()
        held = self._m.held_by_watchdog()
        for ch, v in zip(rec.channels, values, strict=True):
            if ch.physical not in held:
                self._m.outputs[ch.physical] = self._m.stuck.get(ch.physical, v)

    def _write(self, name: str, task, num_samps_per_chan, auto_start, timeout, data_layout, write_array, cast) -> int:
        rec, _ = self._checked(name, task, num_samps_per_chan, auto_start, timeout, data_layout, write_array)
        if not auto_start:
            self._running(rec)
        if len(write_array) != len(rec.channels):
            raise _error(f"{len(write_array)} values for {len(rec.channels)} channels", -200524, rec.name)
        values = [cast(v) for v in write_array]
        rec.writes.append(values)
        if not rec.clocked:
            self._apply(rec, values)
            return 1
        rec.pending = values  # out at the next clock edge
        if self._late(rec, warmup=False):
            raise nidaqmx.errors.DaqWriteError(f"Write did not complete before the arrival of the next sample clock."
                                               f"\n\nTask Name: {rec.name}", self._m.late_code.get(rec.name, WRITE_LATE),
                                               1)
        return 1

    def write_digital_lines(self, task, num_samps_per_chan, auto_start, timeout, data_layout, write_array):
        if write_array.dtype != bool:
            raise TypeError(f"recorder: write_digital_lines takes a bool array, got {write_array.dtype}")
        return self._write("write_digital_lines", task, num_samps_per_chan, auto_start, timeout, data_layout,
                           write_array, bool)

    def write_analog_f64(self, task, num_samps_per_chan, auto_start, timeout, data_layout, write_array):
        return self._write("write_analog_f64", task, num_samps_per_chan, auto_start, timeout, data_layout, write_array,
                           float)

    # -- the system and the device ---------------------------------------------------------------------
    def get_system_info_attribute_string(self, attribute):
        self._checked("get_system_info_attribute_string", attribute)
        if attribute != SYS_DEV_NAMES_ATTR:
            raise AssertionError(f"recorder: system attribute {attribute:#x} not modelled")
        return self._m.device_name if self._m.device_present else ""

    def _device(self, device_name: str) -> DeviceModel:
        if device_name != self._m.device_name or not self._m.device_present:
            raise _error(f"Device identifier is invalid.\n\nDevice Specified: {device_name}", -200220)
        return self._m.device

    def get_device_attribute_string(self, device_name, attribute):
        self._checked("get_device_attribute_string", device_name, attribute)
        dev = self._device(device_name)
        phys = dev.physical(device_name)
        values = {DEV_PRODUCT_TYPE_ATTR: dev.product_type, DEV_AI_PHYSICAL_CHANS_ATTR: ", ".join(phys["ai"]),
                  DEV_AO_PHYSICAL_CHANS_ATTR: ", ".join(phys["ao"]), DEV_CI_PHYSICAL_CHANS_ATTR: ", ".join(phys["ci"]),
                  DEV_DI_LINES_ATTR: ", ".join(phys["di"]), DEV_DO_LINES_ATTR: ", ".join(phys["do"]),
                  DEV_TERMINALS_ATTR: ", ".join(dev.terminals(device_name))}
        if attribute not in values:
            raise AssertionError(f"recorder: device string attribute {attribute:#x} not modelled")
        return values[attribute]

    def get_device_attribute_double_array(self, device_name, attribute):
        self._checked("get_device_attribute_double_array", device_name, attribute)
        if attribute != DEV_AI_VOLTAGE_RNGS_ATTR:
            raise AssertionError(f"recorder: device double-array attribute {attribute:#x} not modelled")
        return [v for pair in self._device(device_name).ai_ranges_v for v in pair]

    def get_physical_chan_attribute_bool(self, physical_channel, attribute):
        self._checked("get_physical_chan_attribute_bool", physical_channel, attribute)
        if attribute not in (PHYS_DO_SAMP_CLK_SUPPORTED_ATTR, PHYS_DI_SAMP_CLK_SUPPORTED_ATTR):
            raise AssertionError(f"recorder: physical channel bool attribute {attribute:#x} not modelled")
        device = physical_channel.split("/", 1)[0]
        dev = self._device(device)
        if physical_channel not in dev.physical(device)["do"]:
            raise _error(f"Physical channel specified does not exist on this device.\n\nPhysical Channel Name: "
                         f"{physical_channel}", PHYSICAL_CHAN_DOES_NOT_EXIST)
        return self._port(physical_channel) in dev.clocked_ports


# NIDAQmx.h, by hand (not from hardware/daqmx_c.py: the double must not trust what it checks)
C_SIGNATURES: dict[str, tuple[Any, ...]] = {
    "DAQmxWaitForNextSampleClock": (ctypes.c_int32, ctypes.c_void_p, ctypes.c_double, ctypes.POINTER(ctypes.c_uint32)),
    "DAQmxSetRealTimeReportMissedSamp": (ctypes.c_int32, ctypes.c_void_p, ctypes.c_uint32),
    "DAQmxSetRealTimeConvLateErrorsToWarnings": (ctypes.c_int32, ctypes.c_void_p, ctypes.c_uint32),
    "DAQmxSetRealTimeNumOfWarmupIters": (ctypes.c_int32, ctypes.c_void_p, ctypes.c_uint32),
    "DAQmxGetExtendedErrorInfo": (ctypes.c_int32, ctypes.POINTER(ctypes.c_char), ctypes.c_uint32),
}


class FakeCLibrary:
    """The NI-DAQmx C library as ctypes sees it: `library[name]` is a C function pointer with
    NI's signature (a ctypes callback into the recorder). Each call is logged like the
    interpreter's; a function not modelled here is a KeyError naming it."""

    def __init__(self, module: FakeNidaqmx, impl: dict[str, Callable[..., int]]):
        self._m = module
        self._impl = impl
        self._keep: list = []  # ctypes callbacks must outlive every call through them

    def __getitem__(self, name: str) -> Any:
        if name not in self._impl:
            raise KeyError(f"recorder: the C function '{name}' is not modelled")
        restype, *argtypes = C_SIGNATURES[name]
        impl = self._impl[name]

        def logged(*args: Any) -> int:
            self._m.log.append((name, None, args))
            try:
                return impl(*args)
            except Exception as exc:  # noqa: BLE001 - a C function cannot raise: the test sees it
                self._m.c_errors.append(exc)
                return -1

        fn = ctypes.CFUNCTYPE(restype, *argtypes)(logged)
        self._keep.append(fn)
        return fn


class FakeNidaqmx:
    """Pass an instance where NidaqRig expects the `nidaqmx` module: the real package's
    submodules, and Tasks and system objects whose C layer is this instance's recorder."""

    constants = nidaqmx.constants
    errors = nidaqmx.errors
    stream_readers = nidaqmx.stream_readers
    stream_writers = nidaqmx.stream_writers

    def __init__(self, product_type: str = "PCIe-6321", device_name: str = "Dev1") -> None:
        self.device = DEVICES[product_type]
        self.device_name = device_name
        self.device_present = True
        self.interpreter = RecordingInterpreter(self)
        self.tasks: list[TaskRecord] = []
        self.by_handle: dict[int, TaskRecord] = {}
        self.log: list[tuple[str, str | None, Any]] = []
        self.inputs: dict[str, Any] = {}
        self.outputs: dict[str, Any] = {}  # what each output line drives now
        self.stuck: dict[str, Any] = {}  # output line -> the level it drives whatever is written (a fault)
        self.fail: dict[str, BaseException] = {}  # C function name -> the error its next call raises
        self.late: dict[str, int] = {}  # task name -> how many of its next clocked calls miss their clock
        self.late_code: dict[str, int] = {}  # task name -> the status a late call reports instead of the usual
        self.c_errors: list[BaseException] = []  # raised inside a C function stand-in
        self.c_library = FakeCLibrary(self, {
            "DAQmxWaitForNextSampleClock": self._c_wait,
            "DAQmxSetRealTimeReportMissedSamp": self._c_setter("report_missed", bool),
            "DAQmxSetRealTimeConvLateErrorsToWarnings": self._c_setter("late_to_warnings", bool),
            "DAQmxSetRealTimeNumOfWarmupIters": self._c_setter("warmup", int),
            "DAQmxGetExtendedErrorInfo": self._c_error_info,
        })
        # where nidaqmx keeps the library it loaded: nidaqmx._lib.lib_importer.windll._library
        self._lib = SimpleNamespace(lib_importer=SimpleNamespace(windll=SimpleNamespace(_library=self.c_library)))
        self.system = SimpleNamespace(
            System=SimpleNamespace(local=lambda: self._with_recorder(nidaqmx.system.System)),
            Device=lambda name: self._with_recorder(nidaqmx.system.Device, name),
            PhysicalChannel=lambda name: self._with_recorder(nidaqmx.system.PhysicalChannel, name),
            WatchdogTask=lambda *args, **kwargs: self._with_recorder(nidaqmx.system.WatchdogTask, *args, **kwargs),
            DOExpirationState=nidaqmx.system.DOExpirationState)
        self._last_error = ""
        self.clock: Callable[[], float] = time.monotonic  # the watchdog timer's time
        self.shaft_ticks: dict[str, int] = {}  # counter -> the shaft's true position, in counter ticks

    def turn_encoder(self, counter: str, to_ticks: int, miscount_ticks: int = 0, index_ticks: int = 0) -> None:
        """Turn the shaft on `counter` (e.g. "Dev1/ctr0") to `to_ticks`, the register miscounting
        `miscount_ticks` on the way; the Z pulse sits at `index_ticks` of the shaft. With Z index
        enabled on the counter's channel, passing it loads zidx_val: the register then reads
        zidx_val + the ticks turned since, whatever it had miscounted before."""
        start = self.shaft_ticks.get(counter, 0)
        register = int(self.inputs.get(counter, 0)) + (to_ticks - start) + miscount_ticks
        chan = next((c for t in self.tasks if not t.closed for c in t.channels
                     if c.physical == counter and c.method == "create_ci_ang_encoder_chan"), None)
        crossed = min(start, to_ticks) <= index_ticks <= max(start, to_ticks) and start != index_ticks
        if chan is not None and chan.options["zidx_enable"] and crossed:
            register = int(chan.options["zidx_val"]) + (to_ticks - index_ticks)
        self.shaft_ticks[counter] = to_ticks
        self.inputs[counter] = register

    # -- the watchdog timer -----------------------------------------------------------------------------
    def _watchdogs(self) -> list[WatchdogTimer]:
        return [t.watchdog for t in self.tasks if t.watchdog is not None and not t.closed]

    def expire_due(self) -> None:
        """A started watchdog timer not reset within its timeout expires now: its lines drive
        their expiration states."""
        now = self.clock()
        for t in self.tasks:
            wd = t.watchdog
            if wd is None or t.closed or not t.started or wd.expired or wd.timeout_s == -1:
                continue
            if now - wd.reset_at_s > wd.timeout_s:
                wd.expired = True
                wd.expirations += 1
                self.outputs.update(wd.states)

    def held_by_watchdog(self) -> set[str]:
        """The lines an expired watchdog holds at their expiration states (writes to them are ignored)."""
        return {line for wd in self._watchdogs() if wd.expired for line in wd.states}

    def watchdog(self) -> WatchdogTimer:
        (wd,) = self._watchdogs()
        return wd

    # -- the C functions beside nidaqmx -----------------------------------------------------------------
    def _task_of(self, handle: int | None) -> TaskRecord:
        rec = self.by_handle.get(handle)
        if rec is None or rec.closed:
            raise AssertionError(f"recorder: C call with task handle {handle}, not an open task")
        return rec

    def _c_wait(self, handle: int | None, timeout: float, is_late: Any) -> int:
        rec = self._task_of(handle)
        if not timeout > 0:
            raise AssertionError(f"recorder: wait timeout {timeout!r} s")
        status, late = self.interpreter._wait_for_next_sample_clock(rec)
        is_late[0] = int(late)
        if status < 0:
            self._last_error = f"Wait for Next Sample Clock detected missed sample clocks.\n\nTask Name: {rec.name}"
        return status

    def _c_setter(self, attribute: str, cast: type) -> Callable[[int | None, int], int]:
        def set_(handle: int | None, value: int) -> int:
            rec = self._task_of(handle)
            if rec.started and rec.timing.get("mode") == "HW_TIMED_SINGLE_POINT":
                self._last_error = f"Cannot set the property while a HWTSP task runs.\n\nTask Name: {rec.name}"
                return CANNOT_SET_PROPERTY_WHEN_HWTSP_RUNNING
            setattr(rec, attribute, cast(value))
            return 0
        return set_

    def _c_error_info(self, buffer: Any, size: int) -> int:
        data = self._last_error.encode()[: size - 1] + b"\0"
        ctypes.memmove(buffer, data, len(data))
        return 0

    # -- nidaqmx objects on the recorder ---------------------------------------------------------------
    @contextmanager
    def _recorder_selected(self):
        real = nidaqmx.utils._select_interpreter
        nidaqmx.utils._select_interpreter = lambda grpc_options=None, interpreter=None: self.interpreter
        try:
            yield
        finally:
            nidaqmx.utils._select_interpreter = real

    def _with_recorder(self, cls: type, *args: Any, **kwargs: Any) -> Any:
        with self._recorder_selected():
            return cls(*args, **kwargs)

    def Task(self, new_task_name="", *, grpc_options=None):  # noqa: N802 - mirrors nidaqmx.Task
        with self._recorder_selected():
            return nidaqmx.Task(new_task_name, grpc_options=grpc_options)

    def task(self, name: str) -> TaskRecord:
        return next(t for t in self.tasks if t.name == name)

    def calls(self) -> list[str]:
        return [name for name, _, _ in self.log]

    def line_levels(self, lines: list[str]) -> list[bool]:
        """What the output lines drive now (the "hardware")."""
        self.expire_due()
        return [self.outputs[line] for line in lines]
