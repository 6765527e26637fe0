"""`GET /api/health` answers from the rig's state as last heard (server/web/health_cache.py); after
a freeze of the web process that answer is old, and a reader must get the state after the freeze,
not the one from before it. The clock is the test's; the refresh thread is real."""

from __future__ import annotations

import asyncio

from server.web.health_cache import HealthCache


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_an_answer_from_before_a_freeze_is_refreshed_before_it_is_read() -> None:
    clock, states, fetches = Clock(), ["running"], []

    def fetch() -> dict:
        fetches.append(clock.t)
        return {"state": states[-1]}

    cache = HealthCache(fetch, period_s=1.0, stale_s=2.0, clock=clock).start()
    try:
        assert cache.get()[0]["state"] == "running"
        clock.t += 12.0  # frozen 12 s; meanwhile the rig tripped
        states.append("tripped")
        asyncio.run(asyncio.wait_for(cache.until_current(), timeout=10.0))
        value, current = cache.get()
        assert value["state"] == "tripped" and current and value["health_age_s"] <= 1.5
    finally:
        cache.stop()


def test_a_current_answer_is_read_without_asking_the_rig_again() -> None:
    clock, fetches = Clock(), []
    cache = HealthCache(lambda: fetches.append(1) or {"state": "idle"}, period_s=1.0, clock=clock).start()
    try:
        clock.t += 1.0
        before = len(fetches)
        asyncio.run(asyncio.wait_for(cache.until_current(), timeout=1.0))
        assert len(fetches) == before  # a flood of health never reaches the rig process
    finally:
        cache.stop()


def test_a_rig_process_that_does_not_answer_is_reported_after_the_catch_up() -> None:
    clock = Clock()
    answers = [{"state": "running"}]

    def fetch() -> dict:
        if not answers:
            raise TimeoutError("no answer in 5 s")
        return answers.pop()

    cache = HealthCache(fetch, period_s=1.0, stale_s=2.0, clock=clock).start()
    try:
        clock.t += 12.0

        async def read() -> None:
            task = asyncio.ensure_future(cache.until_current(catch_up_s=0.5))
            await asyncio.sleep(0.05)
            clock.t += 0.6  # past the catch-up: the reader gives up waiting
            await asyncio.wait_for(task, timeout=5.0)

        asyncio.run(read())
        value, current = cache.get()
        assert not current and "no answer" in value["error"]
    finally:
        cache.stop()
