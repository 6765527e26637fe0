"""The deadman on the web process: while anything drives the rig, the process above the rig
process must prove, at a fixed rate and independently of its request traffic, that it is alive;
when it stops (SIGSTOP, a deadlocked or starved event loop, a crash), the rig goes safe on its own.

The proof travels through shared memory, not the command pipe, so that neither side ever waits
on the other: the web process's event loop increments `beats` every `beat_period_s(timeout_s)`
(a frozen loop freezes the count), and its SIGTERM handler sets `stop` (async-signal-safe: one
store, no lock, no pipe), which the rig process acts on within one poll (25 ms) — before uvicorn
drains a single connection.

A rig process whose parent never beats (`ppam run`, a bare RigClient in a script) is not armed:
the deadman starts counting at the first beat.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from server.control.rt_priority import elevated_priority

DEADMAN_POLL_S = 0.025
IDLE_POLL_S = 0.25
DEFAULT_DEADMAN_S = 0.25
DEADMAN_RANGE_S = (0.05, 30.0)


def beat_period_s(timeout_s: float) -> float:
    """Five beats per timeout: one late beat (a GC pause, a busy loop iteration) never trips."""
    return timeout_s / 5.0


@dataclass
class DeadmanChannel:
    """Two shared-memory cells (multiprocessing RawValue), made by the parent before it spawns the
    rig process and passed to it. Only the parent writes them."""

    beats: Any  # RawValue("Q"): incremented by the parent's event loop
    stop: Any  # RawValue("i"): 1 = the parent is shutting down, go safe now

    @classmethod
    def create(cls, ctx: Any) -> DeadmanChannel:
        return cls(ctx.RawValue("Q", 0), ctx.RawValue("i", 0))

    def beat(self) -> None:
        self.beats.value += 1

    def request_stop(self) -> None:
        self.stop.value = 1

    def rearm(self) -> None:
        """For a new rig process: no stop pending, not armed until the parent beats again."""
        self.stop.value = 0
        self.beats.value = 0


class Deadman:
    """Watches a DeadmanChannel from a thread of the rig process.

    - `busy()`: True while a run or a procedure drives the rig (idle holds valves closed: a
      silent parent then harms nothing, and nothing trips);
    - `on_lost(stalled_s)`: the parent missed `timeout_s` while busy (called once per stall);
    - `on_stop()`: the parent asked for the safe state (its SIGTERM), called once.
    """

    def __init__(self, channel: DeadmanChannel, timeout_s: float, busy: Callable[[], bool],
                 on_lost: Callable[[float], None], on_stop: Callable[[], None],
                 clock: Callable[[], float] = time.monotonic):
        self.channel, self.timeout_s = channel, timeout_s
        self._busy, self._on_lost, self._on_stop, self._clock = busy, on_lost, on_stop, clock
        self._last_beats = 0
        self._last_change = clock()
        self._fired = False
        self._stopped = False
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._main, name="ppam-deadman", daemon=True)

    def start(self) -> Deadman:
        self._thread.start()
        return self

    def close(self) -> None:
        self._quit.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(1.0)

    def poll(self) -> None:
        """One look at the channel (the thread calls it every DEADMAN_POLL_S; tests call it)."""
        if self.channel.stop.value and not self._stopped:
            self._stopped = True
            self._on_stop()
        now = self._clock()
        beats = self.channel.beats.value
        if beats != self._last_beats:
            self._last_beats, self._last_change, self._fired = beats, now, False
            return
        stalled_s = now - self._last_change
        if beats and not self._fired and stalled_s > self.timeout_s and self._busy():
            self._fired = True
            self._on_lost(stalled_s)

    def _main(self) -> None:
        with elevated_priority():
            # at rest nothing is to be done in time: it looks 4 times a second (its wake-ups are
            # part of an idle service's CPU), every DEADMAN_POLL_S while something drives the rig
            while not self._quit.wait(DEADMAN_POLL_S if self._busy() else IDLE_POLL_S):
                try:
                    self.poll()
                except Exception as exc:  # noqa: BLE001 - the deadman must outlive a failing callback
                    print(f"ppam: deadman: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
