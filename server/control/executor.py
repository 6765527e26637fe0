"""The one real-time executor: every tick on the rig, whatever drives it, goes through here.

The shape of ros2_control's controller manager: wait for the tick (the deadline clock on the
simulated rig, the card's sample clock on the card) -> read (through the interlock) -> the
running program's update -> write (through the interlock) -> record -> telemetry. The executor
alone

- paces the ticks and keeps every tick's lateness and compute time (`LoopTiming`);
- counts missed deadlines and hands each to the interlock, whose overrun policy trips a loop
  driving a real plant (`loop.overrun_trip` on the card), for every program that drives the rig
  (all but the idle monitor, which holds it at rest);
- beats and arms the watchdog, and arms the card's own watchdog timer where the rig has one;
- passes every measurement and every write through the interlock (`RigIO`);
- records every tick in the record layout (ppam_core/records.py) into rows allocated before
  the first tick, with the extra columns (air accounting, lateness, compute);
- decimates telemetry;
- counts the calls a tick makes from Python into compiled kernels (program, interlock,
  simulated plant) and into the card's driver (loop.kernel_calls_per_tick,
  loop.driver_calls_per_tick).

What runs on it is a `Program` (server/control/programs.py: the experiment, the procedures'
steps, the idle monitor). Programs follow one another on the same executor without leaving it.

A tick whose measurement shows the interlock tripped writes the safe signals and ends the
program (`tripped`), except for a program that holds the rig at rest (`ends_on_trip` False: the
idle monitor); a stop asked by the operator writes the closed signals and ends it (`stopped`).
Every error path ends in the safe state.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hardware.rig import CardWatchdogExpired
from hardware.rig_io import Measurement, RigIO
from ppam_core import records as rec
from ppam_core.params import ResolvedParams
from ppam_core.records import COLUMNS
from ppam_core.valve_model import accumulate_estimated_flows, fill_joint_torque_nm
from server.control.rt_loop import (
    DeadlineClock,
    Heartbeat,
    LoopTiming,
    RealtimeGrant,
    chunk_ticks,
    realtime_section,
    tick_clock,
    watchdog_timeout_s,
)
from server.runs.storage import N_EXTRA

ChunkSink = Callable[[int, int, np.ndarray, np.ndarray], None]  # (chunk index, tick0, rows, extra)
TelemetrySink = Callable[[dict], None]


class Program(Protocol):
    """What runs on the executor. `period_s`: its tick; `capacity`: at most this many ticks
    (rows are allocated for them before the first); `ends_on_trip`; `watched`: the watchdog is
    armed while it runs; `telemetry_every`: a telemetry message every this many ticks (0: none);
    `gated`: its update's signals already passed the exclusivity rule (a compiled tick applies it
    inline, ppam_core/gating.py), so the interlock only overrides them once tripped;
    `records_torque`: its rows hold the muscle torque already (else filled per chunk here);
    `kernel_calls`: its own calls from Python into compiled kernels so far."""

    kind: str
    rp: ResolvedParams  # the model its record's derived columns (torque, estimated air) are computed with
    period_s: float
    capacity: int
    ends_on_trip: bool
    watched: bool
    telemetry_every: int
    gated: bool
    records_torque: bool
    kernel_calls: int

    def start(self, rows: np.ndarray, estimate_flows: bool) -> np.ndarray | None:
        """Before the first tick: the rows it records into (one per tick). With `estimate_flows`
        (a rig that measures no flow) it may estimate the air itself: it returns the 8
        accumulators it fills, else None (the executor estimates them)."""

    def update(self, tick: int, m: Measurement) -> np.ndarray:
        """The signals to command this tick (int64, 8), from this tick's measurement."""

    def after(self, tick: int, m: Measurement, written: np.ndarray, ended: bool) -> None:
        """After the write (not time-critical): complete this tick's record row, and advance
        unless the tick `ended` the program (tripped, stopped: `update` was not called)."""

    def finished(self) -> bool: ...

    def telemetry(self, tick: int, m: Measurement) -> dict | None:
        """The live sample after `tick` ticks (its last row recorded), or None."""


@dataclass
class ProgramOutcome:
    kind: str
    ticks: int
    end: str  # completed | stopped | tripped | failed
    records: np.ndarray  # (ticks, len(COLUMNS))
    extra: np.ndarray  # (ticks, N_EXTRA)
    accumulators: np.ndarray  # (ticks + 1, 8), zero at the start
    timing: LoopTiming
    error: str | None = None

    @property
    def loop(self) -> dict:
        return self.timing.summary()


def write_gated(io: RigIO, signals: np.ndarray) -> np.ndarray:
    """Write signals that already passed the exclusivity rule: the interlock overrides them
    with the safe signals once tripped. Returns what was written."""
    out, io.supply, io.vent = io.interlock.gated(signals, io.safe_signals)
    io.rig.write(out, io.supply, io.vent)
    return out


class Executor:
    """One per rig service: the only caller of the rig's read and write (through `io`)."""

    def __init__(self, io: RigIO, heartbeat: Heartbeat | None = None):
        self.io = io
        self.heartbeat = heartbeat or Heartbeat()

    def run(self, program: Program, *, stop: threading.Event | None = None, on_chunk: ChunkSink | None = None,
            on_telemetry: TelemetrySink | None = None) -> ProgramOutcome:
        """Run `program` until it finishes, trips, is stopped or reaches its capacity. Everything
        a tick touches is allocated here, before the first; chunks are handed over as views of
        the rows (each row is written once, by its own tick)."""
        io, hb = self.io, self.heartbeat
        interlock = io.interlock
        period_s = program.period_s
        rig = io.rig
        rig.configure_period(period_s)
        interlock.set_tick_period(period_s)
        if program.watched:
            interlock.clear_overruns()  # its ticks count from 0: an earlier program's misses are not its own
        stop = stop or threading.Event()
        capacity = program.capacity
        timing = LoopTiming.allocate(period_s, capacity)
        rows = np.full((capacity, len(COLUMNS)), math.nan)
        extra = np.zeros((capacity, N_EXTRA))
        acc_now = np.zeros(8)
        rig_acc = rig.accumulators()
        acc0 = None if rig_acc is None else rig_acc.copy()
        program_acc = program.start(rows, acc0 is None)
        estimate_here = acc0 is None and program_acc is None
        plant, joint = program.rp.plant, program.rp.plant.joint
        fill_torque = not program.records_torque
        gated = program.gated
        closed, safe = io.closed_signals, io.safe_signals
        per_chunk = chunk_ticks(period_s)
        own_calls = 0
        calls0 = rig.kernel_calls + interlock.kernel_calls
        driver_calls0 = rig.driver_calls
        # an unwatched program (the idle monitor) holds a rig at rest: the deadline clock, no spin,
        # and its late ticks are its own figures, not the interlock's (nothing moves to protect)
        clock = tick_clock(rig, period_s, hb.clock) if program.watched else DeadlineClock(period_s, hb.clock, spin=False)
        timing.timing = rig.timing if program.watched else "software"
        now_ns = hb.clock.now_ns
        telemetry_every = program.telemetry_every if on_telemetry is not None else 0
        end, error = "completed", None
        k = 0
        chunk_i, chunk_start = 0, 0
        with realtime_section() if program.watched else nullcontext(RealtimeGrant()) as grant:
            timing.scheduler, timing.cpu_latency_us = grant.scheduler, grant.cpu_latency_us
            if program.watched:
                hb.arm(watchdog_timeout_s(rig, period_s))
            try:
                rig.arm_card_watchdog()
                clock.start()
                while k < capacity and not program.finished():
                    lateness = clock.wait()
                    t0 = now_ns()
                    m = io.measure()
                    if (m.tripped and program.ends_on_trip) or stop.is_set():
                        written = io.apply(safe if m.tripped else closed)
                        end = "tripped" if m.tripped else "stopped"
                    elif m.tripped:
                        written = io.apply(safe)
                    elif gated:
                        written = write_gated(io, program.update(k, m))
                    else:
                        written = io.apply(program.update(k, m))
                    t1 = now_ns()
                    hb.ns = t1
                    timing.lateness_ns[k] = lateness
                    timing.compute_ns[k] = t1 - t0
                    if clock.missed(t1):
                        timing.missed[k] = True
                        if program.watched:
                            interlock.note_overrun(k)
                    program.after(k, m, written, end != "completed")
                    if acc0 is not None:
                        np.subtract(rig_acc, acc0, out=acc_now)
                    elif estimate_here:
                        accumulate_estimated_flows(plant, m.p1_abs_bar * 1e5, m.p2_abs_bar * 1e5, written, period_s,
                                                   acc_now)
                        own_calls += 1
                    else:
                        acc_now[:] = program_acc
                    e = extra[k]
                    e[:8] = acc_now
                    e[8] = lateness * 1e-9
                    e[9] = (t1 - t0) * 1e-9
                    k += 1
                    timing.ticks = k
                    hb.tick = k
                    if on_chunk is not None and k - chunk_start >= per_chunk:
                        if fill_torque:
                            _fill_torque(rows, chunk_start, k, joint)
                            own_calls += 1
                        on_chunk(chunk_i, chunk_start, rows[chunk_start:k], extra[chunk_start:k])
                        chunk_i, chunk_start = chunk_i + 1, k
                    if telemetry_every and k % telemetry_every == 0:
                        msg = program.telemetry(k, m)
                        if msg is not None:
                            on_telemetry(msg)
                    if end != "completed":
                        break
                    clock.advance(now_ns())
            except Exception as exc:  # every error path ends in the safe state
                end, error = _failed(io, exc, end, None)
            finally:
                if program.watched:
                    hb.disarm()
                try:
                    if k and clock.missed_after_last():
                        timing.missed[k - 1] = True
                    clock.stop()
                except Exception as exc:  # noqa: BLE001 - the program's own outcome is already decided
                    end, error = _failed(io, exc, end, error)
                try:
                    rig.disarm_card_watchdog()
                except Exception as exc:  # noqa: BLE001 - as above
                    end, error = _failed(io, exc, end, error)
        if k > chunk_start:
            if fill_torque:
                _fill_torque(rows, chunk_start, k, joint)
                own_calls += 1
            if on_chunk is not None:
                on_chunk(chunk_i, chunk_start, rows[chunk_start:k], extra[chunk_start:k])
        timing.kernel_calls = rig.kernel_calls + interlock.kernel_calls - calls0 + program.kernel_calls + own_calls
        timing.driver_calls = rig.driver_calls - driver_calls0 if rig.has_driver else None
        acc = np.vstack([np.zeros((1, 8)), extra[:k, :8]])
        return ProgramOutcome(program.kind, k, end, rows[:k], extra[:k], acc, timing, error)


def _failed(io: RigIO, exc: Exception, end: str, error: str | None) -> tuple[str, str]:
    """A failing step trips the interlock (reason `card_watchdog` when the card's own watchdog
    timer expired) and makes the rig safe; the first error is the program's outcome."""
    text = f"{type(exc).__name__}: {exc}"
    io.interlock.trip("card_watchdog" if isinstance(exc, CardWatchdogExpired) else "loop_error", error=text)
    io.rig.go_safe()
    return ("failed", text) if error is None else (end, error)


def _fill_torque(rows: np.ndarray, a: int, b: int, joint) -> None:
    block = rows[a:b]
    fill_joint_torque_nm(block[:, rec.THETA], block[:, rec.P1], block[:, rec.P2], joint, block[:, rec.TORQUE])
