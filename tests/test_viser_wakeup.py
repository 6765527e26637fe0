"""The pinned viser's message buffer, woken safely from the dashboard's threads
(server/web/viser_wakeup.py): the contract the patch relies on, and the event's behaviour."""

from __future__ import annotations

import asyncio
import inspect
import threading

from viser.infra._async_message_buffer import AsyncMessageBuffer

from server.web.viser_wakeup import LoopSafeEvent, install


def test_viser_still_sets_the_event_in_the_callers_thread_then_on_the_loop() -> None:
    """If a viser upgrade changes this, the patch is to be looked at again (or dropped)."""
    source = inspect.getsource(AsyncMessageBuffer.push)
    assert "self.message_event.set()" in source
    assert "call_soon_threadsafe(self.message_event.set)" in source


def test_a_buffer_viser_creates_gets_the_loop_safe_event() -> None:
    install()
    install()  # once is enough; twice changes nothing
    loop = asyncio.new_event_loop()
    try:
        buffer = AsyncMessageBuffer(loop, persistent_messages=False)
        assert type(buffer.message_event) is LoopSafeEvent
    finally:
        loop.close()


def test_a_set_off_the_loop_marks_it_and_touches_no_waiter_the_loop_set_wakes_them() -> None:
    async def scenario() -> tuple[bool, bool, bool]:
        ev = LoopSafeEvent()
        waiter = asyncio.ensure_future(ev.wait())
        await asyncio.sleep(0)  # the waiter is parked in the event's deque
        off_loop = threading.Thread(target=ev.set)
        off_loop.start()
        off_loop.join()
        marked, woken_by_thread = ev.is_set(), waiter.done()
        asyncio.get_running_loop().call_soon_threadsafe(ev.set)
        await asyncio.wait_for(waiter, 5.0)
        return marked, woken_by_thread, waiter.result()

    marked, woken_by_thread, woken = asyncio.run(scenario())
    assert marked and not woken_by_thread and woken
