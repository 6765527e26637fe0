"""The rig process's commands, each declared once: its name (the RigService method it calls),
its arguments in order, how its reply is read, its default timeout and whether it runs on a
thread of its own (a procedure that takes seconds must not hold the pipe). The rig process's
dispatch and RigClient's methods are derived from this table (tests/test_commands.py checks each
against RigService's method). Adding a command: its declaration here and its RigService method.

This module imports nothing heavy: the web process loads it with the client.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


def _none(_: Any) -> None:
    return None


@dataclass(frozen=True)
class Command:
    name: str
    args: tuple[str, ...] = ()  # positional-or-keyword arguments, in order
    defaults: tuple[tuple[str, Any], ...] = ()  # (name, default) of those that may be left out
    extra_kwargs: bool = False  # further keyword arguments pass through (a procedure's plan)
    reply: Callable[[Any], Any] | None = None  # how the answer is read (None: as sent)
    timeout_s: float = 10.0
    long_running: bool = False
    doc: str = ""


COMMANDS: tuple[Command, ...] = (
    Command("start_run", ("config",), (("config", None),), reply=int,
            doc="a partial nested config; the run is stored queued, then running; its id at once"),
    Command("stop_run", reply=bool, doc="end the active run at the next tick; False if none"),
    Command("estop", ("source",), (("source", "operator"),), reply=_none,
            doc="latch the safe state now; `source` names who pressed it"),
    Command("reset", reply=_none, doc="unlatch the interlock (refused while its cause persists or something runs)"),
    Command("set_gains", ("kp", "kd", "ki"), doc="into the running controller and the next run's"),
    Command("valve_test", ("muscle", "signal"), extra_kwargs=True, timeout_s=60.0, long_running=True,
            doc="pulse one valve signal: slope against ISO 6358, pass"),
    Command("leak_test", extra_kwargs=True, timeout_s=60.0, long_running=True,
            doc="fill, close every valve, judge one muscle's slope"),
    Command("calibration_point", ("p_bar_abs", "samples"), (("samples", 50),), timeout_s=40.0, long_running=True,
            doc="mean volts of both pressure channels at a known pressure"),
    Command("store_calibration", ("pressures_bar_abs", "volts"), doc="fit and store the calibration"),
    Command("rig_check", ("step", "signal"), (("signal", None),), extra_kwargs=True, timeout_s=90.0,
            long_running=True, doc="one bring-up step: channels, swing, valve"),
    Command("record_rig_check", ("checks",), timeout_s=5.0, doc="the table as a rig-level event"),
    Command("audit", ("kind", "detail", "run_id"), (("run_id", None),), timeout_s=5.0,
            doc="an operator action as an event (this process is not a database writer)"),
    Command("start_series", ("plan",), reply=int, doc="a validated series plan with its complete config; its id"),
    Command("resume_series", ("series_id",), reply=int, doc="continue a stopped series"),
    Command("end_series", ("how",), (("how", "stopped"),), reply=bool,
            doc="end the running series: stopped (resumable) or cancelled; False if none"),
    Command("health", timeout_s=5.0, doc="state, pid, backend, run and series ids, trip, loop, storage"),
)
BY_NAME = {c.name: c for c in COMMANDS}


def bind(cmd: Command, args: tuple, kwargs: dict) -> dict[str, Any]:
    """The keyword arguments the rig process calls the method with; TypeError like a call's."""
    if len(args) > len(cmd.args):
        raise TypeError(f"{cmd.name}() takes {len(cmd.args)} positional arguments but {len(args)} were given")
    out = dict(cmd.defaults)
    out.update(zip(cmd.args, args, strict=False))
    for name, value in kwargs.items():
        if name not in cmd.args and not cmd.extra_kwargs:
            raise TypeError(f"{cmd.name}() got an unexpected keyword argument '{name}'")
        out[name] = value
    missing = [a for a in cmd.args if a not in out]
    if missing:
        raise TypeError(f"{cmd.name}() missing required arguments: {', '.join(missing)}")
    return out
