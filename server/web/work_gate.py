"""A bound on the web process's expensive requests (offline simulations for comparison, PDF
reports, identifications): each takes from 0.1 s to minutes of CPU and tens to hundreds of MB,
so a handful of clients asking at once would starve the event loop and grow the process without
limit. At most `slots` run at once and `waiting` more queue; anything beyond is answered at once
with 503 and Retry-After (`Busy`). These routes also need credentials: an anonymous caller gets
none of this work.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from contextlib import contextmanager
from typing import Any, TypeVar

T = TypeVar("T")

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

    def _admit(self, what: str) -> None:
        with self._lock:
            if self._admitted >= self.slots + self.waiting:
                self.refused += 1
                raise Busy(f"busy: {self._admitted} expensive requests ({what} among them) are running or "
                           f"waiting; try again in {RETRY_AFTER_S} s")
            self._admitted += 1

    def _release(self) -> None:
        with self._lock:
            self._admitted -= 1

    @contextmanager
    def _slot(self) -> Iterator[None]:
        """For an admitted request: wait for a slot, hold it for the block, then give the place back."""
        try:
            with self._running:
                yield
        finally:
            self._release()

    @contextmanager
    def admitted(self, what: str) -> Iterator[None]:
        """Hold a slot for the block (waiting for one among the `waiting`), or raise Busy. It
        blocks while it waits: for a route run in the thread pool, never on the event loop (refused
        there: `run`)."""
        if _on_an_event_loop():
            raise RuntimeError("WorkGate.admitted would block the event loop: await WorkGate.run there")
        self._admit(what)
        with self._slot():
            yield

    async def run(self, what: str, executor: Executor, fn: Callable[..., T], *args: Any) -> T:
        """fn(*args) in a slot on `executor`, for a route on the event loop: the loop never waits
        for the slot (a loop blocked on it could not finish the requests that hold the slots).
        Busy at once beyond the waiting ones. The request counts as admitted until fn has ended,
        also when its client has gone meanwhile."""
        self._admit(what)

        def in_slot() -> T:
            with self._slot():
                return fn(*args)

        try:
            future = executor.submit(in_slot)
        except BaseException:
            self._release()
            raise
        # shielded: a cancelled request must not cancel a task queued on the executor, whose
        # release would then never run
        return await asyncio.shield(asyncio.wrap_future(future))


def _on_an_event_loop() -> bool:
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return False
    return True
