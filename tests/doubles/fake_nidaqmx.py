"""TEST DOUBLE — no NI driver and no card on this machine.

NI's real `nidaqmx` package with only its bottom layer replaced: every Task is created with a
`RecordingInterpreter` in place of nidaqmx's LibraryInterpreter (the ctypes calls into the
NI-DAQmx C library). Everything above it is NI's own code — Task, the channel collections and
channels (with __slots__: a wrong attribute is an AttributeError), Timing, the stream readers
and writers, the enums of nidaqmx.constants, the errors — so a wrong method, keyword,
attribute, enum or array type fails here as it would on a rig.

The recorder checks every C-layer call against its signature in
nidaqmx._base_interpreter.BaseInterpreter, logs it, models the tasks (channels, started,
timing) and answers reads with the inputs a test sets. It knows nothing of real hardware
timing: a late hardware-timed read happens when a test asks for one (`late_reads`).
"""

from __future__ import annotations

import inspect
import itertools
from dataclasses import dataclass, field
from typing import Any

import nidaqmx
import nidaqmx.constants
import nidaqmx.errors
import nidaqmx.stream_readers
import nidaqmx.stream_writers
import nidaqmx.utils
from nidaqmx._base_interpreter import BaseInterpreter
from nidaqmx.constants import AcquisitionType, SampleTimingType

# DAQmx attribute ids the recorder interprets (nidaqmx/task/_task.py, _timing.py)
TASK_NAME_ATTR = 0x1276
SAMP_TIMING_TYPE_ATTR = 0x1347
READ_NOT_COMPLETE_BEFORE_SAMP_CLK = -209800


@dataclass
class ChannelRecord:
    kind: str  # ai | ci | do | di | ao
    method: str  # the C function that created it, e.g. create_ci_ang_encoder_chan
    physical: str
    options: dict[str, Any]
    attributes: dict[int, Any] = field(default_factory=dict)


@dataclass
class TaskRecord:
    handle: int
    name: str
    channels: list[ChannelRecord] = field(default_factory=list)
    started: bool = False
    closed: bool = False
    timing: dict[str, Any] = field(default_factory=lambda: {"type": "on_demand"})
    writes: list[list] = field(default_factory=list)


def _signature(name: str) -> inspect.Signature:
    return inspect.signature(getattr(BaseInterpreter, name))


class RecordingInterpreter:
    """Stands in for nidaqmx's LibraryInterpreter (one per FakeNidaqmx, shared by its tasks)."""

    def __init__(self, module: FakeNidaqmx):
        self._m = module
        self._handles = itertools.count(1)
        self._late = False

    # -- every other C function: signature-checked, logged, no effect ------------------------------
    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or not callable(getattr(BaseInterpreter, name, None)):
            raise AttributeError(f"DAQmx has no C function '{name}'")
        sig = _signature(name)

        def call(*args: Any, **kwargs: Any) -> None:
            bound = sig.bind(self, *args, **kwargs)
            self._record(name, bound)
            return None

        return call

    def _record(self, name: str, bound: inspect.BoundArguments) -> TaskRecord | None:
        args = {k: v for k, v in bound.arguments.items() if k != "self"}
        rec = self._m.by_handle.get(args.get("task"))
        self._m.log.append((name, rec.name if rec else None, args))
        fail = self._m.fail.pop(name, None)
        if fail is not None:
            raise fail
        if rec is not None and rec.closed:
            raise nidaqmx.errors.DaqError("Task specified is invalid or does not exist.", -200088, rec.name)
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

    def start_task(self, task):
        rec, _ = self._checked("start_task", task)
        rec.started = True

    def stop_task(self, task):
        rec, _ = self._checked("stop_task", task)
        rec.started = False

    def clear_task(self, task):
        rec, _ = self._checked("clear_task", task)
        rec.started, rec.closed = False, True

    def get_task_attribute_string(self, task, attribute):
        rec, _ = self._checked("get_task_attribute_string", task, attribute)
        if attribute != TASK_NAME_ATTR:
            raise AssertionError(f"recorder: task string attribute {attribute:#x} not modelled")
        return rec.name

    # -- channels ------------------------------------------------------------------------------------
    def _channel(self, kind: str, name: str, *args: Any) -> None:
        rec, opts = self._checked(name, *args)
        if rec.started:
            raise nidaqmx.errors.DaqError("Specified operation cannot be performed while the task is running.",
                                          -200479, rec.name)
        physical = opts.get("physical_channel", opts.get("counter", opts.get("lines")))
        rec.channels.append(ChannelRecord(kind, name, physical, opts))

    def create_ai_voltage_chan(self, task, physical_channel, name_to_assign_to_channel, terminal_config, min_val,
                               max_val, units, custom_scale_name):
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

    def set_chan_attribute_string(self, task, channel, attribute, value):
        rec, _ = self._checked("set_chan_attribute_string", task, channel, attribute, value)
        ch = next(c for c in rec.channels if c.physical == channel)
        ch.attributes[attribute] = value

    # -- timing --------------------------------------------------------------------------------------
    def cfg_samp_clk_timing(self, task, rate, source, active_edge, sample_mode, samps_per_chan):
        rec, opts = self._checked("cfg_samp_clk_timing", task, rate, source, active_edge, sample_mode, samps_per_chan)
        if rec.started:
            raise nidaqmx.errors.DaqError("Specified property cannot be set while the task is running.", -200557, rec.name)
        rec.timing = {"type": "sample_clock", "rate": rate, "source": source,
                      "mode": AcquisitionType(sample_mode).name}

    def set_timing_attribute_int32(self, task, attribute, value):
        rec, _ = self._checked("set_timing_attribute_int32", task, attribute, value)
        if attribute == SAMP_TIMING_TYPE_ATTR and value == SampleTimingType.ON_DEMAND.value:
            rec.timing = {"type": "on_demand"}

    # -- reads and writes ------------------------------------------------------------------------------
    def _running(self, rec: TaskRecord) -> None:
        if not rec.started:
            raise nidaqmx.errors.DaqError("The task is not running.", -200474, rec.name)

    def read_analog_f64(self, task, num_samps_per_chan, timeout, fill_mode, read_array):
        rec, _ = self._checked("read_analog_f64", task, num_samps_per_chan, timeout, fill_mode, read_array)
        self._running(rec)
        late = self._m.late_reads and rec.timing.get("mode") == "HW_TIMED_SINGLE_POINT" and not self._late
        self._late = bool(late)
        if late:  # the read after a late one is on time again (it waited for the next clock)
            self._m.late_reads -= 1
            raise nidaqmx.errors.DaqReadError(
                "Attempted to read a sample beyond the final sample acquired.\n\nTask Name: " + rec.name,
                READ_NOT_COMPLETE_BEFORE_SAMP_CLK, 0, rec.name)
        for i, ch in enumerate(rec.channels):
            read_array[i] = float(self._m.inputs[ch.physical])
        return read_array, 1

    def read_counter_scalar_f64(self, task, timeout):
        rec, _ = self._checked("read_counter_scalar_f64", task, timeout)
        self._running(rec)
        return float(self._m.inputs[rec.channels[0].physical])

    def read_digital_lines(self, task, num_samps_per_chan, timeout, fill_mode, read_array):
        rec, _ = self._checked("read_digital_lines", task, num_samps_per_chan, timeout, fill_mode, read_array)
        self._running(rec)
        for i, ch in enumerate(rec.channels):
            read_array[i] = bool(self._m.inputs[ch.physical])
        return read_array, 1, 1

    def _write(self, name: str, task, num_samps_per_chan, auto_start, timeout, data_layout, write_array, cast) -> int:
        rec, _ = self._checked(name, task, num_samps_per_chan, auto_start, timeout, data_layout, write_array)
        if not auto_start:
            self._running(rec)
        if len(write_array) != len(rec.channels):
            raise nidaqmx.errors.DaqError(f"{len(write_array)} values for {len(rec.channels)} channels", -200524, rec.name)
        values = [cast(v) for v in write_array]
        rec.writes.append(values)
        for ch, v in zip(rec.channels, values, strict=True):
            self._m.outputs[ch.physical] = v
        return 1

    def write_digital_lines(self, task, num_samps_per_chan, auto_start, timeout, data_layout, write_array):
        if write_array.dtype != bool:
            raise TypeError(f"recorder: write_digital_lines takes a bool array, got {write_array.dtype}")
        return self._write("write_digital_lines", task, num_samps_per_chan, auto_start, timeout, data_layout,
                           write_array, bool)

    def write_analog_f64(self, task, num_samps_per_chan, auto_start, timeout, data_layout, write_array):
        return self._write("write_analog_f64", task, num_samps_per_chan, auto_start, timeout, data_layout, write_array,
                           float)


class FakeNidaqmx:
    """Pass an instance where NidaqRig expects the `nidaqmx` module: the real package's
    submodules, and Tasks whose C layer is this instance's recorder."""

    constants = nidaqmx.constants
    errors = nidaqmx.errors
    stream_readers = nidaqmx.stream_readers
    stream_writers = nidaqmx.stream_writers

    def __init__(self) -> None:
        self.interpreter = RecordingInterpreter(self)
        self.tasks: list[TaskRecord] = []
        self.by_handle: dict[int, TaskRecord] = {}
        self.log: list[tuple[str, str | None, dict]] = []
        self.inputs: dict[str, Any] = {}
        self.outputs: dict[str, Any] = {}
        self.fail: dict[str, BaseException] = {}  # C function name -> the error its next call raises
        self.late_reads = 0  # hardware-timed AI reads that report a missed sample clock

    def Task(self, new_task_name="", *, grpc_options=None):  # noqa: N802 - mirrors nidaqmx.Task
        real = nidaqmx.utils._select_interpreter
        nidaqmx.utils._select_interpreter = lambda grpc_options=None, interpreter=None: self.interpreter
        try:
            return nidaqmx.Task(new_task_name, grpc_options=grpc_options)
        finally:
            nidaqmx.utils._select_interpreter = real

    def task(self, name: str) -> TaskRecord:
        return next(t for t in self.tasks if t.name == name)

    def calls(self) -> list[str]:
        return [name for name, _, _ in self.log]
