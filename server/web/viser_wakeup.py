"""viser 1.1.1 (pinned) wakes a connection's message buffer from the thread that queues a message:
`AsyncMessageBuffer.push` calls `message_event.set()` in the caller's thread (so synchronous
code sees it at once), then `call_soon_threadsafe(message_event.set)` for the loop. The dashboard
queues from viser's callback threads and its updater; asyncio.Event is not thread-safe, and the
first set raced the loop's wait() on the event's waiters: `RuntimeError: deque mutated during
iteration` in the caller, after the first message of a file download (the report's PDF never
arrived) or before the loop was woken for an update. The buffer's event becomes one that, off its
loop, only marks itself set; the thread-safe call that push() makes next wakes the waiters."""

from __future__ import annotations

import asyncio

from viser.infra import _async_message_buffer


class LoopSafeEvent(asyncio.Event):
    def set(self) -> None:
        loop = getattr(self, "_loop", None)  # asyncio's loop-bound mixin: the loop of the first wait()
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:  # no loop in this thread: a callback or updater thread
            running = None
        on_loop = running is not None and (loop is None or running is loop)
        self._value = True
        if on_loop:
            for waiter in self._waiters:
                if not waiter.done():
                    waiter.set_result(True)


def install() -> None:
    """Every message buffer viser creates from now on gets a LoopSafeEvent (idempotent)."""
    buffer = _async_message_buffer.AsyncMessageBuffer
    if getattr(buffer.__init__, "ppam_loop_safe", False):
        return
    plain_init = buffer.__init__

    def __init__(self, *args, **kwargs) -> None:  # noqa: N807 - replaces the dataclass's own
        plain_init(self, *args, **kwargs)
        self.message_event = LoopSafeEvent()

    __init__.ppam_loop_safe = True  # type: ignore[attr-defined]
    buffer.__init__ = __init__
