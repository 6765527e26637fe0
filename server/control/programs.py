"""What runs on the executor (server/control/executor.py): the experiment, the procedures' steps
(valve pulses, leak holds, the rig check's steps, calibration holds), and the idle monitor.

A procedure is written as a generator: it yields the signals to command on the next tick and
receives that tick's measurement back (`m = yield signals`), so its steps read top to bottom
(preset, hold, pulse) while the executor owns every tick. `run_procedure` runs one and turns
how it ended into the procedures' errors: tripped -> ProcedureTripped (the ticks so far kept),
stopped -> ProcedureRefused, a refusal raised by the procedure itself passes through untouched.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hardware.rig_io import Measurement, RigIO
from ppam_core import records as rec
from ppam_core.controller import Controller
from ppam_core.gating import gate_signals
from ppam_core.params import ResolvedParams
from ppam_core.signals import N_SIGNALS
from ppam_core.tick import ExperimentBinding, experiment_tick, record_row, step
from ppam_core.valve_model import accumulate_estimated_flows, fill_joint_torque_nm
from server.control.errors import ProcedureRefused, ProcedureTripped, trip_cause
from server.control.executor import ChunkSink, Executor, ProgramOutcome, TelemetrySink
from server.control.rt_loop import TELEMETRY_HZ, Heartbeat
from server.runs.channels import RowTelemetry

Steps = Generator[np.ndarray, Measurement, Any]


def warm_up(rp: ResolvedParams) -> None:
    """Load every compiled kernel the executor calls per tick before the first deadline (a first
    call reads the on-disk cache: milliseconds)."""
    # A one-row block's column views count as contiguous: a specialisation of its own, apart from
    # the strided one of every longer block. Both are loaded: a program's chunks are long (else a
    # first-chunk stall), its last chunk may hold one row (else a compile after it, seconds of CPU).
    tmp = np.zeros((2, len(rec.COLUMNS)))
    for b in (2, 1):
        block = tmp[0:b]
        fill_joint_torque_nm(block[:, rec.THETA], block[:, rec.P1], block[:, rec.P2], rp.plant.joint, block[:, rec.TORQUE])
    accumulate_estimated_flows(rp.plant, 2e5, 2e5, np.zeros(N_SIGNALS, dtype=np.int64), 0.002, np.zeros(8))
    signals = np.zeros(N_SIGNALS, dtype=np.int64)
    gate_signals(signals, signals.copy())  # the interlock's gate


def _warm_up_experiment(controller: Controller, rp: ResolvedParams) -> None:
    """...and the experiment's: its compiled tick and its record of a tick without a step."""
    warm_up(rp)
    c = Controller(controller.params)
    rows = np.zeros((1, len(rec.COLUMNS)))
    b = ExperimentBinding(c.params, rp.plant, c.state, c.out, c.signals, np.zeros(8), 1.0, rp.controller.sample_time_s,
                          True)
    step(b, rows, 0, 0.0, 0.0, 0.0, 2.0, 2.0)
    record_row(b, rows, 0, 0.0, 0.0, 0.0, 2.0, 2.0, c.signals)


def fill_measured(rows: np.ndarray, k: int, t_s: float, m: Measurement, atm_bar: float, written: np.ndarray) -> None:
    """The record row k of a tick that computed nothing but its signals: time, measured angle
    and velocity, gauge pressures, the signals as written (the rest stays NaN)."""
    rows[k, rec.T_S] = t_s
    rows[k, rec.THETA] = m.theta_rad
    rows[k, rec.OMEGA] = m.omega_rad_s
    rows[k, rec.P1] = m.p1_abs_bar - atm_bar
    rows[k, rec.P2] = m.p2_abs_bar - atm_bar
    rows[k, rec.SIGNAL_COLUMNS] = written


class ExperimentProgram:
    """A run: the controller (ppam_core's, the one the offline simulator runs) for n_ticks, on
    the compiled tick (ppam_core/tick.py): one kernel call per tick steps the controller, gates
    its signals and fills the tick's record row, torque (and, on the card, estimated air)
    included. Its parameters are bound at start(); set_gains reaches the binding."""

    kind = "run"
    ends_on_trip = True
    watched = True
    gated = True
    records_torque = True

    def __init__(self, controller: Controller, rp: ResolvedParams, n_ticks: int, run_id: int | None = None):
        self.controller, self.rp, self.capacity, self.run_id = controller, rp, n_ticks, run_id
        self.period_s = rp.controller.sample_time_s
        self.telemetry_every = max(1, int(round(1.0 / (TELEMETRY_HZ * self.period_s))))
        self._atm_bar = rp.plant.pneu.atm_pa * 1e-5
        self.kernel_calls = 0
        self._acc = np.zeros(8)
        self._rows = np.zeros((0, len(rec.COLUMNS)))
        self._binding = None
        _warm_up_experiment(controller, rp)

    def start(self, rows: np.ndarray, estimate_flows: bool) -> np.ndarray | None:
        c = self.controller
        self._rows = rows
        self._binding = ExperimentBinding(c.params, self.rp.plant, c.state, c.out, c.signals, self._acc, self._atm_bar,
                                          self.period_s, estimate_flows)
        c.binding = self._binding
        return self._acc if estimate_flows else None

    def update(self, tick: int, m: Measurement) -> np.ndarray:
        b = self._binding
        experiment_tick(b.cp, b.plant, b.state, b.out, b.signals, b.acc, self._rows, tick, tick * self.period_s,
                        m.theta_rad, m.omega_rad_s, m.p1_abs_bar, m.p2_abs_bar, b.atm_bar, b.period_s, b.estimate_flows)
        self.kernel_calls += 1
        return self.controller.signals

    def after(self, tick: int, m: Measurement, written: np.ndarray, ended: bool) -> None:
        if ended:  # no step this tick: its row with the signals the interlock wrote
            record_row(self._binding, self._rows, tick, tick * self.period_s, m.theta_rad, m.omega_rad_s,
                       m.p1_abs_bar, m.p2_abs_bar, written)
            self.kernel_calls += 1
        elif written is not self.controller.signals:  # tripped from another thread since the measurement
            self._rows[tick, rec.SIGNAL_COLUMNS] = written

    def finished(self) -> bool:
        return False  # its capacity ends it

    def telemetry(self, tick: int, m: Measurement) -> dict:
        return telemetry_message(self._rows[tick - 1], self.run_id, tick, m)


@dataclass
class ProcedureContext:
    """What a procedure's steps see: the guarded rig's signals (`io.closed_signals`,
    `io.safe_signals`), the measurement of the tick just run (`m`), ticks run so far (`k`)."""

    io: RigIO
    period_s: float
    k: int = 0
    m: Measurement | None = None

    def ticks(self, duration_s: float) -> int:
        return max(1, int(round(duration_s / self.period_s)))


@dataclass
class ProcedureProgram:
    """A procedure's steps (a generator of signals, see the module docstring) on the executor."""

    kind: str
    steps: Callable[[ProcedureContext], Steps]
    rp: ResolvedParams
    period_s: float
    max_s: float  # the steps never take longer (rows are allocated for it)
    io: RigIO
    ends_on_trip: bool = True
    watched: bool = True
    telemetry_every: int = 0
    gated: bool = False
    records_torque: bool = False
    kernel_calls: int = 0  # none of its own: the procedures' steps call the kernels' Python originals (`.py_func`)
    result: Any = None
    error: BaseException | None = None
    _done: bool = False
    _pending: np.ndarray | None = None
    _gen: Steps | None = field(default=None, repr=False)
    _rows: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.capacity = int(math.ceil(self.max_s / self.period_s)) + 1
        self.ctx = ProcedureContext(self.io, self.period_s)
        self._atm_bar = self.rp.plant.pneu.atm_pa * 1e-5
        warm_up(self.rp)

    def start(self, rows: np.ndarray, estimate_flows: bool) -> np.ndarray | None:
        self._rows = rows
        return None

    def update(self, tick: int, m: Measurement) -> np.ndarray:
        if self._gen is None:
            self._start(m)
        return self.io.closed_signals if self._pending is None else self._pending

    def after(self, tick: int, m: Measurement, written: np.ndarray, ended: bool) -> None:
        fill_measured(self._rows, tick, tick * self.period_s, m, self._atm_bar, written)
        if ended or self._done:
            return
        self.ctx.k, self.ctx.m = tick + 1, m
        if self._gen is None:  # a tick the interlock held safe before the steps began (read-only steps)
            self._start(m)
            return
        self._advance(m)

    def _start(self, m: Measurement) -> None:
        self.ctx.m = m
        self._gen = self.steps(self.ctx)
        self._advance(None)

    def _advance(self, m: Measurement | None) -> None:
        """The steps' signals for the next tick (None: their first); `_done` once they end."""
        try:
            self._pending = self._gen.send(m)
        except StopIteration as stop:
            self._pending, self.result, self._done = None, stop.value, True
        except Exception as exc:  # noqa: BLE001 - a procedure's own refusal: raised again by run_procedure
            self._pending, self.error, self._done = None, exc, True

    def finished(self) -> bool:
        return self._done

    def telemetry(self, tick: int, m: Measurement) -> dict | None:
        return None


def run_procedure(executor: Executor, program: ProcedureProgram,
                  stop: threading.Event | None = None) -> tuple[Any, ProgramOutcome]:
    """Run the procedure's steps; its result (the generator's return value) and the outcome."""
    outcome = executor.run(program, stop=stop)
    if program.error is not None:
        raise program.error
    if outcome.end == "tripped":
        exc = ProcedureTripped(f"interlock tripped during the test: {trip_cause(executor.io.interlock.trip_record)}")
        exc.record, exc.outcome = outcome.records, outcome  # an aborted procedure keeps its data
        raise exc
    if outcome.end == "stopped":
        raise ProcedureRefused("test stopped")
    if outcome.end == "failed":
        raise ProcedureTripped(f"the loop failed during the test: {outcome.error}")
    if not program.finished():
        raise ProcedureTripped(f"{program.kind} did not finish within its {program.max_s:g} s")
    return program.result, outcome


class IdleProgram:
    """Between programs: valves closed (safe while tripped), the interlocks live (e-stop input,
    overpressure, sensors), telemetry at IDLE_TELEMETRY_HZ and at once when the state changes.
    Not watched (a stall harms nothing at rest) and run at normal priority. `until()` True ends it
    (a job is waiting); `on_tick(m)` sees every measurement (the service logs trips from it)."""

    kind = "idle"
    ends_on_trip = False
    watched = False
    telemetry_every = 1
    gated = False
    records_torque = False
    kernel_calls = 0

    def __init__(self, io: RigIO, rp: ResolvedParams, period_s: float, until: Callable[[], bool],
                 message: Callable[[Measurement], dict | None], on_tick: Callable[[Measurement], None],
                 segment_s: float = 10.0):
        self.io, self.rp, self.period_s = io, rp, period_s
        self.capacity = max(1, int(round(segment_s / period_s)))
        self._until, self._message, self._on_tick = until, message, on_tick
        self._atm_bar = rp.plant.pneu.atm_pa * 1e-5
        self._rows: np.ndarray | None = None

    def start(self, rows: np.ndarray, estimate_flows: bool) -> np.ndarray | None:
        self._rows = rows
        return None

    def update(self, tick: int, m: Measurement) -> np.ndarray:
        return self.io.closed_signals

    def after(self, tick: int, m: Measurement, written: np.ndarray, ended: bool) -> None:
        fill_measured(self._rows, tick, tick * self.period_s, m, self._atm_bar, written)
        self._on_tick(m)

    def finished(self) -> bool:
        return self._until()

    def telemetry(self, tick: int, m: Measurement) -> dict | None:
        return self._message(m)


def telemetry_message(row: np.ndarray, run_id: int | None, tick: int, m: Measurement) -> RowTelemetry:
    """The decimated live sample (~50 Hz) sent to the web process: the tick's record row as it
    is (server/runs/channels.py's RowTelemetry; the web process puts it in display units)."""
    return RowTelemetry(kind="telemetry", run_id=run_id, tick=tick, t_s=float(row[rec.T_S]), row=row.tolist(),
                        tripped=bool(m.tripped))


def run_experiment(io: RigIO, controller: Controller, rp: ResolvedParams, n_ticks: int, *,
                   on_chunk: ChunkSink, on_telemetry: TelemetrySink | None = None,
                   stop: threading.Event | None = None, heartbeat: Heartbeat | None = None,
                   run_id: int | None = None) -> ProgramOutcome:
    """One experiment of n_ticks at the controller's sample time, on an executor of its own."""
    program = ExperimentProgram(controller, rp, n_ticks, run_id)
    return Executor(io, heartbeat).run(program, stop=stop, on_chunk=on_chunk, on_telemetry=on_telemetry)
