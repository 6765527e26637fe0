"""TEST DOUBLE — no NI driver on this machine.

A stand-in for the small part of the `nidaqmx` package that NidaqRig uses: `Task` with its
ai/ci/do/ao/di channel collections, `read`, `write`, `start`, `stop`, `close`, and the enums
of `nidaqmx.constants`. It records every channel created and every value written, in order,
and returns the inputs a test sets. It checks nothing about real hardware timing.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any


class TerminalConfiguration(enum.Enum):
    DEFAULT = -1
    RSE = 10083
    NRSE = 10078
    DIFF = 10106
    PSEUDO_DIFF = 12529


class LineGrouping(enum.Enum):
    CHAN_PER_LINE = 0
    CHAN_FOR_ALL_LINES = 1


class Edge(enum.Enum):
    RISING = 10280
    FALLING = 10171


class CountDirection(enum.Enum):
    COUNT_UP = 10128
    COUNT_DOWN = 10124
    EXTERNAL_SOURCE = 10326


class EncoderType(enum.Enum):
    X_1 = 10090
    X_2 = 10091
    X_4 = 10092
    TWO_PULSE_COUNTING = 10313


class EncoderZIndexPhase(enum.Enum):
    AHIGH_BHIGH = 10040
    AHIGH_BLOW = 10041
    ALOW_BHIGH = 10042
    ALOW_BLOW = 10043


class AngleUnits(enum.Enum):
    DEGREES = 10146
    RADIANS = 10273
    TICKS = 10304


@dataclass
class FakeChannel:
    kind: str
    physical: str
    options: dict[str, Any]
    attributes: dict[str, Any] = field(default_factory=dict)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in ("kind", "physical", "options", "attributes"):
            object.__setattr__(self, name, value)
        else:
            self.attributes[name] = value


class _Collection:
    def __init__(self, task: FakeTask, kind: str):
        self._task, self._kind = task, kind

    def _add(self, physical: str, **options: Any) -> FakeChannel:
        if self._task.started:
            raise RuntimeError("fake nidaqmx: channel added to a started task")
        ch = FakeChannel(self._kind, physical, options)
        self._task.channels.append(ch)
        self._task.module.log.append(("add_channel", self._task.name, self._kind, physical))
        return ch


class _AI(_Collection):
    def add_ai_voltage_chan(self, physical_channel: str, **kw: Any) -> FakeChannel:
        return self._add(physical_channel, **kw)


class _CI(_Collection):
    def add_ci_count_edges_chan(self, counter: str, **kw: Any) -> FakeChannel:
        return self._add(counter, method="count_edges", **kw)

    def add_ci_ang_encoder_chan(self, counter: str, **kw: Any) -> FakeChannel:
        return self._add(counter, method="ang_encoder", **kw)


class _DO(_Collection):
    def add_do_chan(self, lines: str, **kw: Any) -> FakeChannel:
        return self._add(lines, **kw)


class _AO(_Collection):
    def add_ao_voltage_chan(self, physical_channel: str, **kw: Any) -> FakeChannel:
        return self._add(physical_channel, **kw)


class _DI(_Collection):
    def add_di_chan(self, lines: str, **kw: Any) -> FakeChannel:
        return self._add(lines, **kw)


class FakeTask:
    def __init__(self, module: FakeNidaqmx, new_task_name: str = ""):
        self.module, self.name = module, new_task_name
        self.channels: list[FakeChannel] = []
        self.started = self.closed = False
        self.ai_channels, self.ci_channels = _AI(self, "ai"), _CI(self, "ci")
        self.do_channels, self.ao_channels, self.di_channels = _DO(self, "do"), _AO(self, "ao"), _DI(self, "di")
        self.writes: list[Any] = []
        module.tasks.append(self)

    def start(self) -> None:
        self.started = True
        self.module.log.append(("start", self.name))

    def stop(self) -> None:
        self.started = False
        self.module.log.append(("stop", self.name))

    def close(self) -> None:
        self.closed = True
        self.module.log.append(("close", self.name))

    def read(self) -> Any:
        if self.closed or not self.started:
            raise RuntimeError(f"fake nidaqmx: read on task '{self.name}' that is not running")
        values = [self.module.inputs[ch.physical] for ch in self.channels]
        return values if len(values) > 1 else values[0]

    def write(self, data: Any) -> int:
        if self.closed or not self.started:
            raise RuntimeError(f"fake nidaqmx: write on task '{self.name}' that is not running")
        if self.module.fail_writes:
            raise RuntimeError("fake nidaqmx: injected write failure")
        values = list(data) if isinstance(data, list) else [data]
        if len(values) != len(self.channels):
            raise ValueError(f"fake nidaqmx: {len(values)} values for {len(self.channels)} channels")
        self.writes.append(values)
        self.module.log.append(("write", self.name, tuple(values)))
        for ch, v in zip(self.channels, values, strict=True):
            self.module.outputs[ch.physical] = v
        return 1


class FakeNidaqmx:
    """Pass an instance where NidaqRig expects the `nidaqmx` module."""

    def __init__(self) -> None:
        self.tasks: list[FakeTask] = []
        self.log: list[tuple] = []
        self.inputs: dict[str, Any] = {}
        self.outputs: dict[str, Any] = {}
        self.fail_writes = False
        self.constants = SimpleNamespace(
            TerminalConfiguration=TerminalConfiguration, LineGrouping=LineGrouping, Edge=Edge,
            CountDirection=CountDirection, EncoderType=EncoderType,
            EncoderZIndexPhase=EncoderZIndexPhase, AngleUnits=AngleUnits,
        )

    def Task(self, new_task_name: str = "") -> FakeTask:  # noqa: N802 - mirrors nidaqmx.Task
        return FakeTask(self, new_task_name)

    def task(self, name: str) -> FakeTask:
        return next(t for t in self.tasks if t.name == name)
