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
from ppam_core.controller import OUT_SIZE, Controller
from ppam_core.joint import muscle_geometry
from ppam_core.params import ResolvedParams
from ppam_core.plant import joint_torque_nm
from ppam_core.records import fill_record
from ppam_core.signals import N_SIGNALS
from ppam_core.valve_model import accumulate_estimated_flows, fill_joint_torque_nm
from server.control.errors import ProcedureRefused, ProcedureTripped, trip_cause
from server.control.executor import ChunkSink, Executor, ProgramOutcome, TelemetrySink
from server.control.rt_loop import TELEMETRY_HZ, Heartbeat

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
    accumulate_estimated_flows(rp.plant.pneu, 2e5, 2e5, np.zeros(N_SIGNALS, dtype=np.int64), 0.002, np.zeros(8))


def _warm_up_experiment(rp: ResolvedParams) -> None:
    """...and those the experiment adds: the controller, the record fill, telemetry's torque."""
    warm_up(rp)
    Controller(rp.controller).step(0.0, 0.0, 0.0, 2.0, 2.0)
    fill_record(np.zeros(len(rec.COLUMNS)), 0.0, 0.0, math.nan, 0.0, 0.0, math.nan, np.zeros(OUT_SIZE),
                np.zeros(N_SIGNALS, dtype=np.int64))
    joint_torque_nm(0.0, 0.0, 1.0, 1.0)  # telemetry_message calls it from Python


def fill_measured(row: np.ndarray, t_s: float, m: Measurement, atm_bar: float, written: np.ndarray) -> None:
    """The record row of a tick that computed nothing but its signals: time, measured angle and
    velocity, gauge pressures, the signals as written (the rest stays NaN)."""
    row[rec.T_S] = t_s
    row[rec.THETA] = m.theta_rad
    row[rec.OMEGA] = m.omega_rad_s
    row[rec.P1] = m.p1_abs_bar - atm_bar
    row[rec.P2] = m.p2_abs_bar - atm_bar
    row[rec.SIGNAL_COLUMNS] = written


class ExperimentProgram:
    """A run: the controller (ppam_core's, the one the offline simulator runs) for n_ticks."""

    kind = "run"
    ends_on_trip = True
    watched = True

    def __init__(self, controller: Controller, rp: ResolvedParams, n_ticks: int, run_id: int | None = None):
        self.controller, self.rp, self.capacity, self.run_id = controller, rp, n_ticks, run_id
        self.period_s = rp.controller.sample_time_s
        self.telemetry_every = max(1, int(round(1.0 / (TELEMETRY_HZ * self.period_s))))
        self._atm_bar = rp.plant.pneu.atm_pa * 1e-5
        self._joint = rp.plant.joint
        _warm_up_experiment(rp)

    def update(self, tick: int, m: Measurement) -> np.ndarray:
        return self.controller.step(tick * self.period_s, m.theta_rad, m.omega_rad_s, m.p1_abs_bar, m.p2_abs_bar)

    def after(self, tick: int, m: Measurement, written: np.ndarray, row: np.ndarray, ended: bool) -> None:
        fill_record(row, tick * self.period_s, m.theta_rad, m.omega_rad_s, m.p1_abs_bar - self._atm_bar,
                    m.p2_abs_bar - self._atm_bar, math.nan, self.controller.out, written)

    def finished(self) -> bool:
        return False  # its capacity ends it

    def telemetry(self, row: np.ndarray, tick: int, m: Measurement) -> dict:
        return telemetry_message(row, self.run_id, tick, m, self._joint)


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
    result: Any = None
    error: BaseException | None = None
    _done: bool = False
    _pending: np.ndarray | None = None
    _gen: Steps | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.capacity = int(math.ceil(self.max_s / self.period_s)) + 1
        self.ctx = ProcedureContext(self.io, self.period_s)
        self._atm_bar = self.rp.plant.pneu.atm_pa * 1e-5
        warm_up(self.rp)

    def update(self, tick: int, m: Measurement) -> np.ndarray:
        if self._gen is None:
            self._start(m)
        return self.io.closed_signals if self._pending is None else self._pending

    def after(self, tick: int, m: Measurement, written: np.ndarray, row: np.ndarray, ended: bool) -> None:
        fill_measured(row, tick * self.period_s, m, self._atm_bar, written)
        if ended or self._done:
            return
        self.ctx.k, self.ctx.m = tick + 1, m
        if self._gen is None:  # a tick the interlock held safe before the steps began (read-only steps)
            self._start(m)
            return
        self._pending = self._advance(lambda: self._gen.send(m))

    def _start(self, m: Measurement) -> None:
        self.ctx.m = m
        self._gen = self.steps(self.ctx)
        self._pending = self._advance(lambda: next(self._gen))

    def _advance(self, step: Callable[[], np.ndarray]) -> np.ndarray | None:
        try:
            return step()
        except StopIteration as stop:
            self.result, self._done = stop.value, True
        except Exception as exc:  # noqa: BLE001 - a procedure's own refusal: raised again by run_procedure
            self.error, self._done = exc, True
        return None

    def finished(self) -> bool:
        return self._done

    def telemetry(self, row: np.ndarray, tick: int, m: Measurement) -> dict | None:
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

    def __init__(self, io: RigIO, rp: ResolvedParams, period_s: float, until: Callable[[], bool],
                 message: Callable[[Measurement], dict | None], on_tick: Callable[[Measurement], None],
                 segment_s: float = 10.0):
        self.io, self.rp, self.period_s = io, rp, period_s
        self.capacity = max(1, int(round(segment_s / period_s)))
        self._until, self._message, self._on_tick = until, message, on_tick
        self._atm_bar = rp.plant.pneu.atm_pa * 1e-5

    def update(self, tick: int, m: Measurement) -> np.ndarray:
        return self.io.closed_signals

    def after(self, tick: int, m: Measurement, written: np.ndarray, row: np.ndarray, ended: bool) -> None:
        fill_measured(row, tick * self.period_s, m, self._atm_bar, written)
        self._on_tick(m)

    def finished(self) -> bool:
        return self._until()

    def telemetry(self, row: np.ndarray, tick: int, m: Measurement) -> dict | None:
        return self._message(m)


def telemetry_message(row: np.ndarray, run_id: int | None, tick: int, m: Measurement, joint) -> dict:
    """The decimated live sample (~50 Hz) sent to the web process; see RigClient."""
    t1 = muscle_geometry(row[rec.THETA], joint, 1)[1]
    t2 = muscle_geometry(row[rec.THETA], joint, 2)[1]
    return {
        "kind": "telemetry", "run_id": run_id, "tick": tick, "t_s": float(row[rec.T_S]),
        "theta_deg": math.degrees(row[rec.THETA]), "theta_des_deg": math.degrees(row[rec.THETA_DES]),
        "p1_bar": float(row[rec.P1]), "p2_bar": float(row[rec.P2]),
        "p1_des_bar": float(row[rec.P1_DES]), "p2_des_bar": float(row[rec.P2_DES]),
        "ps_nm": float(row[rec.PS]), "torque_des_nm": float(row[rec.TORQUE_DES]),
        "torque_nm": float(joint_torque_nm(row[rec.P1], row[rec.P2], t1, t2)),
        "signals": [int(x) for x in row[rec.SIGNAL_COLUMNS]], "tripped": bool(m.tripped),
    }


def run_experiment(io: RigIO, controller: Controller, rp: ResolvedParams, n_ticks: int, *,
                   on_chunk: ChunkSink, on_telemetry: TelemetrySink | None = None,
                   stop: threading.Event | None = None, heartbeat: Heartbeat | None = None,
                   run_id: int | None = None) -> ProgramOutcome:
    """One experiment of n_ticks at the controller's sample time, on an executor of its own."""
    program = ExperimentProgram(controller, rp, n_ticks, run_id)
    return Executor(io, heartbeat).run(program, stop=stop, on_chunk=on_chunk, on_telemetry=on_telemetry)
