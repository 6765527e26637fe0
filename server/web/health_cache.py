"""The rig process's health as the web process last heard it, so that `GET /api/health` (open to
anyone who reaches the port) never makes a round trip to the rig: a flood of it costs the web
process only its own work, and the rig process nothing.

One thread asks the rig process every `period_s`, and at once when poked (a command answered, a
status message in the telemetry: the state changed). A command's caller refreshes before it
answers (`refresh_now`), so a client that reads health right after its own e-stop sees the trip.
An answer older than `stale_s` is reported as not answering. A reader that finds the answer
older than one missed refresh (the web process was frozen, or the rig process was slow) waits,
without holding the event loop, up to `catch_up_s` for the refresh it pokes: a process that
resumes never reports the rig's state from before its freeze as current.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable

HEALTH_PERIOD_S = 1.0
HEALTH_STALE_S = 2.0
HEALTH_CATCH_UP_S = 1.0


class HealthCache:
    def __init__(self, fetch: Callable[[], dict], period_s: float = HEALTH_PERIOD_S, stale_s: float = HEALTH_STALE_S,
                 clock: Callable[[], float] = time.monotonic):
        self._fetch, self.period_s, self.stale_s, self._clock = fetch, period_s, stale_s, clock
        self._value: dict | None = None
        self._error: str | None = "not asked yet"
        self._at = -float("inf")
        self._lock = threading.Lock()  # one fetch at a time
        self._poke = threading.Event()
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> HealthCache:
        self.refresh_now()
        self._thread = threading.Thread(target=self._main, name="ppam-health", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._quit.set()
        self._poke.set()

    def poke(self) -> None:
        """The rig's state changed: ask again soon (from any thread; never waits)."""
        self._poke.set()

    def refresh_now(self) -> None:
        with self._lock:
            try:
                value, error = self._fetch(), None
            except Exception as exc:  # noqa: BLE001 - health must answer whatever the rig process does
                value, error = None, f"{type(exc).__name__}: {exc}"
            now = self._clock()
            if value is not None:
                self._value, self._at = value, now
            self._error = error

    def get(self) -> tuple[dict, bool]:
        """(the last answer with its `health_age_s`, whether it is current). Without a running
        thread (a LabService used in-process) every call asks."""
        if self._thread is None:
            self.refresh_now()
        age = self._clock() - self._at
        if self._value is None:
            return {"error": self._error or "no answer yet"}, False
        current = age <= self.stale_s and self._error is None
        out = {**self._value, "health_age_s": round(age, 3)}
        if not current:
            out["error"] = self._error or f"no answer from the rig process for {age:.1f} s"
        return out, current

    async def until_current(self, catch_up_s: float = HEALTH_CATCH_UP_S) -> None:
        """Return once the answer is no older than 1.5 refresh periods, or after `catch_up_s`."""
        if self._thread is None or self._clock() - self._at <= 1.5 * self.period_s:
            return
        self.poke()
        deadline = self._clock() + catch_up_s
        while self._clock() - self._at > 1.5 * self.period_s and self._clock() < deadline:
            await asyncio.sleep(0.01)

    def _main(self) -> None:
        while not self._quit.is_set():
            self._poke.wait(self.period_s)
            self._poke.clear()
            if not self._quit.is_set():
                self.refresh_now()
