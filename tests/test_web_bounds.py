"""What a client can hold of the web process and of the e-stop listener (docs/reliability.md):
connection caps, head deadlines and sizes on a real uvicorn with the service's protocol class
(small limits, so the test runs in seconds; the full-size floods are the bench's), the bounded
pool of expensive requests, rate-limited log lines, wrong-token limits, and the deadman's rule.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from types import SimpleNamespace

import httpx
import pytest
import uvicorn
from serve_process import free_port

from server.control.deadman import Deadman
from server.control.estop_listener import EstopEndpoint, EstopListener
from server.web.bounded_http import BoundedHttpProtocol, ConnectionLimits
from server.web.log_limit import RateLimitedLog
from server.web.login_limit import FailedLogins, FailedTokens
from server.web.work_gate import Busy, WorkGate

LIMITS = ConnectionLimits(max_connections=40, max_per_client=20, head_timeout_s=0.5, max_head_bytes=4096,
                          max_headers=20)


async def hello(scope, receive, send) -> None:
    await send({"type": "http.response.start", "status": 200, "headers": [(b"content-type", b"text/plain")]})
    await send({"type": "http.response.body", "body": b"ok"})


@contextmanager
def bounded_server(limits: ConnectionLimits = LIMITS) -> Iterator[tuple[int, type[BoundedHttpProtocol]]]:
    port = free_port()
    protocol = BoundedHttpProtocol.configured(limits)
    server = uvicorn.Server(uvicorn.Config(hello, host="127.0.0.1", port=port, http=protocol, log_level="error",
                                           loop="asyncio", lifespan="off"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    try:
        yield port, protocol
    finally:
        server.should_exit = True
        thread.join(10)


def closed_by_peer(sock: socket.socket, within_s: float) -> bool:
    sock.settimeout(within_s)
    try:
        return sock.recv(1024) == b""
    except TimeoutError:
        return False
    except ConnectionResetError:
        return True


def test_connections_over_the_per_client_cap_are_closed_at_once_and_the_service_answers_after() -> None:
    with bounded_server() as (port, protocol):
        held = [socket.create_connection(("127.0.0.1", port)) for _ in range(LIMITS.max_per_client)]
        extra = socket.create_connection(("127.0.0.1", port))
        assert closed_by_peer(extra, 2.0)  # refused before a byte was read
        assert protocol.refused >= 1
        for s in held:
            s.close()
        deadline = time.monotonic() + 5
        while True:  # the held ones are counted out as their close arrives
            try:
                if httpx.get(f"http://127.0.0.1:{port}/", timeout=2).text == "ok":
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline
            time.sleep(0.05)


def test_a_head_that_never_completes_is_closed_after_the_head_timeout() -> None:
    with bounded_server() as (port, _):
        silent = socket.create_connection(("127.0.0.1", port))
        half = socket.create_connection(("127.0.0.1", port))
        half.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        assert closed_by_peer(silent, 5.0) and closed_by_peer(half, 5.0)


def test_a_head_too_large_or_with_too_many_fields_is_431() -> None:
    with bounded_server() as (port, _):
        for headers in ({"X-Big": "a" * 8000}, {f"X-{i}": "1" for i in range(30)}):
            r = httpx.get(f"http://127.0.0.1:{port}/", headers=headers, timeout=5)
            assert r.status_code == 431
        assert httpx.get(f"http://127.0.0.1:{port}/", timeout=5).text == "ok"


def test_the_expensive_pool_refuses_beyond_its_slots_and_queue() -> None:
    gate = WorkGate(slots=1, waiting=1)
    release = threading.Event()
    entered = threading.Event()

    def hold() -> None:
        with gate.admitted("a report"):
            entered.set()
            release.wait(10)

    first = threading.Thread(target=hold)
    first.start()
    entered.wait(5)
    second = threading.Thread(target=hold)  # waits for the slot
    second.start()
    time.sleep(0.1)
    with pytest.raises(Busy, match="try again"), gate.admitted("a comparison"):
        pass
    release.set()
    first.join(5)
    second.join(5)
    with gate.admitted("a report"):  # free again
        pass
    assert gate.refused == 1


def test_an_async_expensive_request_waits_for_its_slot_off_the_event_loop() -> None:
    gate = WorkGate(slots=1, waiting=2)
    pool = ThreadPoolExecutor(max_workers=3)
    release = threading.Event()

    def held() -> str:
        release.wait(10)
        return "report"

    async def scenario() -> None:
        first, second, third = (asyncio.create_task(gate.run("a report", pool, held)) for _ in range(3))
        await asyncio.sleep(0.05)  # the loop turns while one holds the slot and two wait for it
        with pytest.raises(Busy, match="try again"):  # 1 slot + 2 waiting: a fourth is refused at once
            await gate.run("a comparison", pool, held)
        third.cancel()  # its client gone: its task still runs, then gives its place back
        release.set()
        assert await first == await second == "report"
        with pytest.raises(asyncio.CancelledError):
            await third

    async def three_again(again: ThreadPoolExecutor) -> list[str]:
        return await asyncio.gather(*(gate.run("a report", again, held) for _ in range(3)))

    async def blocking_wait_on_the_loop() -> None:
        with gate.admitted("a report"):
            pass

    asyncio.run(scenario())
    pool.shutdown(wait=True)  # the cancelled request's work too: it holds its place until it has ended
    with ThreadPoolExecutor(max_workers=3) as again:
        assert asyncio.run(three_again(again)) == ["report"] * 3  # every place was given back
    with pytest.raises(RuntimeError, match="block the event loop"):
        asyncio.run(blocking_wait_on_the_loop())
    assert gate.refused == 1


FREED_HEAP_PROBE = """
from server.heap import return_freed_heap
def rss_mb():
    return int(open("/proc/self/statm").read().split()[1]) * 4096 / 1e6
passing = [bytes(2000) + bytes([i % 256]) for i in range(100_000)]  # ~200 MB from malloc, as a report's
kept = [bytearray(600) for _ in range(1000)]  # allocated after it: glibc cannot shrink its heap's top
before = rss_mb()
del passing
freed = rss_mb()
return_freed_heap()
print(before, freed, rss_mb())
"""


def test_the_web_process_gives_a_passing_allocation_back_to_the_os() -> None:
    out = subprocess.run([sys.executable, "-c", FREED_HEAP_PROBE], capture_output=True, text=True, check=True,
                         timeout=60).stdout
    before, freed, trimmed = (float(v) for v in out.split())
    assert freed > before - 50  # freed by Python, still held by the allocator
    assert trimmed < freed - 150  # given back


def test_repeated_log_lines_are_held_back_and_counted() -> None:
    now = [0.0]
    limiter = RateLimitedLog(burst=3, window_s=60.0, clock=lambda: now[0])

    def record() -> logging.LogRecord:
        return logging.LogRecord("asyncio", logging.ERROR, __file__, 1, "socket.accept() out of system resource",
                                 None, None)

    passed = [limiter.filter(record()) for _ in range(1000)]
    assert sum(passed) == 3 and limiter.suppressed == 997
    now[0] = 61.0
    late = record()
    assert limiter.filter(late) and "997 more like this held back" in late.getMessage()


def test_wrong_tokens_are_limited_per_client_and_overall_and_a_pause_recovers() -> None:
    now = [100.0]
    tokens = FailedTokens(burst=3, per_s=1.0, overall_burst=5, overall_per_s=1.0, report_s=10.0, clock=lambda: now[0])
    reports = [tokens.record_failure("10.0.0.1") for _ in range(3)]
    assert reports == [1, None, None]  # audited: the first, then counts at most every 10 s
    assert tokens.retry_after_s("10.0.0.1") == 1 and tokens.retry_after_s("10.0.0.2") == 0
    tokens.record_failure("10.0.0.2")
    tokens.record_failure("10.0.0.3")  # five in all: everyone waits now
    assert tokens.retry_after_s("10.0.0.4") >= 1
    now[0] += 3.0
    assert tokens.retry_after_s("10.0.0.1") == 0 and tokens.retry_after_s("10.0.0.4") == 0
    now[0] += 20.0
    assert tokens.record_failure("10.0.0.1") == 3  # the two held back, and this one


def test_failed_logins_are_limited_overall_too() -> None:
    now = [0.0]
    logins = FailedLogins(max_failures=5, window_s=60.0, max_overall=8, clock=lambda: now[0])
    for i in range(8):  # one address each: no client reaches its own limit
        logins.record_failure(f"127.0.0.{i + 2}")
    assert logins.retry_after_s("127.0.0.99") == 60
    now[0] = 60.5
    assert logins.retry_after_s("127.0.0.99") == 0


def test_the_deadman_trips_only_a_busy_rig_once_per_stall_and_acts_on_stop() -> None:
    now = [0.0]
    channel = SimpleNamespace(beats=SimpleNamespace(value=0), stop=SimpleNamespace(value=0))
    busy = [True]
    lost: list[float] = []
    stops: list[bool] = []
    d = Deadman(channel, 0.25, busy=lambda: busy[0], on_lost=lost.append, on_stop=lambda: stops.append(True),
                clock=lambda: now[0])
    now[0] = 5.0
    d.poll()
    assert not lost  # never beaten: not armed (ppam run, a bare RigClient)
    channel.beats.value = 1
    d.poll()
    for t in (5.1, 5.2, 5.25):
        now[0] = t
        d.poll()
    assert not lost
    now[0] = 5.3
    d.poll()
    d.poll()
    assert lost == [pytest.approx(0.3)]  # once per stall
    channel.beats.value = 2
    d.poll()
    busy[0] = False
    now[0] = 9.0
    d.poll()
    assert len(lost) == 1  # idle: a silent parent harms nothing
    channel.stop.value = 1
    d.poll()
    d.poll()
    assert stops == [True]


def test_the_estop_listener_drops_its_oldest_connection_to_take_a_new_one() -> None:
    stopped: list[str] = []
    endpoint = EstopEndpoint(host="127.0.0.1", port=0, dashboard_port=1, token="t" * 20, cookie_name="ppam_session_1")
    listener = EstopListener(endpoint, estop=lambda who: stopped.append(who) or {"state": "tripped"},
                             state=lambda: {"state": "idle"}, max_connections=8).start()
    try:
        idle = [socket.create_connection(("127.0.0.1", listener.port)) for _ in range(30)]
        r = httpx.post(listener.url, headers={"Authorization": "Bearer " + "t" * 20}, timeout=5)
        assert r.status_code == 200 and stopped == ["api-token"]
        assert sum(closed_by_peer(s, 0.5) for s in idle) >= 30 - 8
        for s in idle:
            s.close()
    finally:
        listener.close()
