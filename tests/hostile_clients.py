"""A bounded flood of hostile connection attempts against a `ppam serve` on loopback, run as its
own process (so that its CPU use is not the test's): `IN_FLIGHT` attempts are kept open at
once for `seconds`, then it stops by itself and prints one JSON line of counts.

Each attempt is one of
- `ws`: a websocket upgrade of /ws/telemetry without credentials (refused at the handshake);
- `foreign`: the same with a valid bearer token but a foreign Origin (refused);
- `idle`: a TCP connection that sends half a request line and then nothing until the end
  (a slow client holding a socket).

Prints `ready` once the first `in_flight` attempts are all started, so the caller can measure
while the flood is at full strength. Refuses any address that is not loopback.

    python tests/hostile_clients.py http://127.0.0.1:PORT TOKEN --in-flight 2000 --seconds 10 [--nice 19]

`--nice 19`: a real attacker's CPU is another machine's; niced, the flood on this machine takes
only the CPU the service leaves, so what is measured is the service's own handling of it.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import json
import os
import sys
import time
from urllib.parse import urlsplit

import websockets

KINDS = ("ws", "ws", "foreign", "idle")  # half unauthenticated upgrades, a quarter each of the others


async def _attempt(kind: str, host: str, port: int, token: str, until: float, counts: dict[str, int]) -> None:
    url = f"ws://{host}:{port}/ws/telemetry"
    try:
        if kind == "idle":
            _, writer = await asyncio.open_connection(host, port)
            writer.write(b"GET /ws/telemetry HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            await writer.drain()
            await asyncio.sleep(max(0.0, until - time.monotonic()))
            writer.close()
            counts["idle_held"] += 1
            return
        headers = {"Authorization": f"Bearer {token}", "Origin": "http://evil.example"} if kind == "foreign" else {}
        async with websockets.connect(url, additional_headers=headers, open_timeout=10):
            counts["accepted"] += 1  # must stay 0
    except websockets.InvalidStatus:
        counts["refused"] += 1
    except (OSError, TimeoutError, websockets.WebSocketException):
        counts["failed"] += 1


async def flood(url: str, token: str, in_flight: int, seconds: float) -> dict[str, int]:
    parts = urlsplit(url)
    host, port = parts.hostname or "", parts.port or 80
    if not ipaddress.ip_address(host).is_loopback:
        raise SystemExit(f"hostile_clients: {host} is not a loopback address")
    until = time.monotonic() + seconds
    counts = {"started": 0, "refused": 0, "accepted": 0, "failed": 0, "idle_held": 0}

    async def worker(i: int, started: asyncio.Event) -> None:
        first = True
        while time.monotonic() < until:
            counts["started"] += 1
            task = asyncio.create_task(_attempt(KINDS[i % len(KINDS)], host, port, token, until, counts))
            if first:
                started.set()
                first = False
            await task

    events = [asyncio.Event() for _ in range(in_flight)]
    workers = [asyncio.create_task(worker(i, events[i])) for i in range(in_flight)]
    await asyncio.gather(*(e.wait() for e in events))
    print("ready", flush=True)
    await asyncio.gather(*workers)
    return counts


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("url")
    p.add_argument("token")
    p.add_argument("--in-flight", type=int, default=2000)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--nice", type=int, default=0, help="lower this process's priority (os.nice)")
    a = p.parse_args()
    if a.nice:
        os.nice(a.nice)
    counts = asyncio.run(flood(a.url, a.token, a.in_flight, a.seconds))
    print(json.dumps(counts), flush=True)
    sys.exit(0)


if __name__ == "__main__":
    main()
