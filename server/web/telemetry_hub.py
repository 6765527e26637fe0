"""Fan-out of the controller's decimated telemetry inside the web process.

The controller publishes ~50 Hz messages (programs.telemetry_message during a run: the tick's
record row, put in display units here in the web process, server/runs/channels.py's
`telemetry_in_units`; the idle monitor's between runs). The hub keeps the latest message, a rolling window of the current
run for the live plots, and a bounded queue per websocket subscriber: a slow browser never
slows the hub, let alone the loop.

Websocket viewers (`/ws/telemetry`) are capped (`PPAM_MAX_VIEWERS`, default 64: `subscribe`
answers None beyond it) and each has a bounded queue; a viewer whose queue fills up (it stopped
reading, or reads slower than 50 Hz for ~2.5 s) is marked `behind` and dropped by its endpoint,
once, and counted (`viewers_dropped`): its queue never grows and nothing more is sent to it.
"""

from __future__ import annotations

import asyncio
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from server.runs.channels import BY_NAME, telemetry_in_units, with_valve_counts

WINDOW_S = 10.0  # what the live plots show
MAX_RATE_HZ = 100.0  # ring capacity headroom over the 50 Hz stream
SUBSCRIBER_QUEUE = 128  # ~2.5 s of 50 Hz telemetry: a viewer further behind is dropped
MAX_VIEWERS_ENV = "PPAM_MAX_VIEWERS"
DEFAULT_MAX_VIEWERS = 64


def max_viewers_from_env(environ: dict[str, str] | None = None) -> int:
    env = os.environ if environ is None else environ
    raw = env.get(MAX_VIEWERS_ENV, "").strip()
    if not raw:
        return DEFAULT_MAX_VIEWERS
    try:
        value = int(raw)
    except ValueError:
        value = -1
    if value < 1:
        raise ValueError(f"{MAX_VIEWERS_ENV} = {raw!r}: expected a whole number >= 1")
    return value

# Channels of the live window, in the order of `window()` arrays.
WINDOW_CHANNELS = ("t_s", *BY_NAME)


def _row(msg: dict[str, Any]) -> list[float]:
    return [float(msg.get(name, math.nan)) for name in WINDOW_CHANNELS]


class _Subscriber:
    def __init__(self, loop: asyncio.AbstractEventLoop, queue_size: int = SUBSCRIBER_QUEUE):
        self.loop = loop
        self.queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=queue_size)
        self.behind = asyncio.Event()  # set once, when the queue is full: the viewer is dropped

    def offer(self, msg: dict[str, Any]) -> None:  # runs on the subscriber's event loop
        if self.behind.is_set():
            return
        if self.queue.full():
            self.behind.set()
            return
        self.queue.put_nowait(msg)


class TelemetryHub:
    def __init__(self, window_s: float = WINDOW_S, max_viewers: int = DEFAULT_MAX_VIEWERS,
                 queue_size: int = SUBSCRIBER_QUEUE):
        self.max_viewers = max_viewers
        self._queue_size = queue_size
        self.viewers_dropped = 0  # fell behind and were disconnected
        self.viewers_refused = 0  # over max_viewers
        self._lock = threading.Lock()
        self._capacity = int(window_s * MAX_RATE_HZ)
        self._window: deque[list[float]] = deque(maxlen=self._capacity)
        self._window_run: int | None = None
        self._latest: dict[str, Any] | None = None
        self._latest_status: dict[str, Any] | None = None
        self._subscribers: set[_Subscriber] = set()
        self._listeners: list[Callable[[dict[str, Any]], None]] = []
        self._arrivals: deque[float] = deque(maxlen=200)
        self.received = 0

    # -- input (any thread) ----------------------------------------------------------------------
    def publish(self, msg: dict[str, Any]) -> None:
        kind = msg.get("kind")
        with self._lock:
            if kind == "telemetry":
                with_valve_counts(telemetry_in_units(msg))
                self.received += 1
                self._arrivals.append(time.monotonic())
                self._latest = msg
                run_id = msg.get("run_id")
                if run_id is not None:
                    if run_id != self._window_run:
                        self._window.clear()
                        self._window_run = run_id
                    self._window.append(_row(msg))
            elif kind == "status":
                self._latest_status = msg
            subscribers = list(self._subscribers)
            listeners = list(self._listeners)
        for sub in subscribers:
            try:
                sub.loop.call_soon_threadsafe(sub.offer, msg)
            except RuntimeError:  # its loop has closed; unsubscribe() will follow
                pass
        for fn in listeners:
            fn(msg)

    # -- output ------------------------------------------------------------------------------------
    def add_listener(self, fn: Callable[[dict[str, Any]], None]) -> None:
        """Called on the publishing thread for every message: keep it short."""
        with self._lock:
            self._listeners.append(fn)

    def subscribe(self) -> _Subscriber | None:
        """A new viewer's queue, or None when `max_viewers` are already subscribed."""
        sub = _Subscriber(asyncio.get_running_loop(), self._queue_size)
        with self._lock:
            if len(self._subscribers) >= self.max_viewers:
                self.viewers_refused += 1
                return None
            self._subscribers.add(sub)
        return sub

    def unsubscribe(self, sub: _Subscriber) -> None:
        with self._lock:
            self._subscribers.discard(sub)
            if sub.behind.is_set():
                self.viewers_dropped += 1

    @property
    def latest(self) -> dict[str, Any] | None:
        return self._latest

    @property
    def latest_status(self) -> dict[str, Any] | None:
        return self._latest_status

    def window(self, span_s: float | None = None) -> tuple[int | None, np.ndarray]:
        """(run id, array (samples, len(WINDOW_CHANNELS))) of the current or last run: all the ring
        holds (up to twice WINDOW_S at 50 Hz: the workspace scrolls back into it), or its last
        `span_s` seconds (the dashboard's plots show what their title says)."""
        with self._lock:
            rows = list(self._window)
            run_id = self._window_run
        arr = np.array(rows, dtype=np.float64) if rows else np.zeros((0, len(WINDOW_CHANNELS)))
        if span_s is not None and len(arr):
            arr = arr[arr[:, 0] >= arr[-1, 0] - span_s]
        return run_id, arr

    def rate_hz(self) -> float:
        """Arrival rate over the last ~200 messages (0 when the stream is silent for 1 s)."""
        with self._lock:
            a = list(self._arrivals)
        if len(a) < 2 or time.monotonic() - a[-1] > 1.0:
            return 0.0
        return (len(a) - 1) / (a[-1] - a[0])

    def subscriber_count(self) -> int:
        with self._lock:
            return len(self._subscribers)
