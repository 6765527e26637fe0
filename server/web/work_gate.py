"""A bound on the web process's expensive requests (offline simulations for comparison, PDF
reports, identifications): each takes from 0.1 s to minutes of CPU and tens to hundreds of MB,
so a handful of clients asking at once would starve the event loop and grow the process without
limit. At most `slots` run at once and `waiting` more queue; anything beyond is answered at once
with 503 and Retry-After (`Busy`). These routes also need credentials: an anonymous caller gets
none of this work.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

EXPENSIVE_SLOTS = 2
EXPENSIVE_WAITING = 4
RETRY_AFTER_S = 2


class Busy(Exception):
    """HTTP 503 with Retry-After: too many expensive requests already."""

    retry_after_s = RETRY_AFTER_S


class WorkGate:
    def __init__(self, slots: int = EXPENSIVE_SLOTS, waiting: int = EXPENSIVE_WAITING):
        self.slots, self.waiting = slots, waiting
        self._running = threading.BoundedSemaphore(slots)
        self._admitted = 0
        self._lock = threading.Lock()
        self.refused = 0

    @contextmanager
    def admitted(self, what: str) -> Iterator[None]:
        """Hold a slot for the block (waiting for one among the `waiting`), or raise Busy."""
        with self._lock:
            if self._admitted >= self.slots + self.waiting:
                self.refused += 1
                raise Busy(f"busy: {self._admitted} expensive requests ({what} among them) are running or "
                           f"waiting; try again in {RETRY_AFTER_S} s")
            self._admitted += 1
        try:
            with self._running:
                yield
        finally:
            with self._lock:
                self._admitted -= 1
