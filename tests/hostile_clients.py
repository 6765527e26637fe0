"""A bounded flood of hostile clients against a `ppam serve` on loopback, run as its own process
(so that its CPU use is not the test's): `IN_FLIGHT` attempts are kept going at once for
`seconds`, then it stops by itself and prints one JSON line of counts.

Floods (`--kind`):
- `mixed` (default): each attempt one of
  - `ws`: a websocket upgrade of /ws/telemetry without credentials (refused at the handshake);
  - `foreign`: the same with a valid bearer token but a foreign Origin (refused);
  - `idle`: a TCP connection that sends half a request line and then nothing until the end;
- `health`: keep-alive connections each sending `GET /api/health` back to back (unauthenticated);
- `upgrade`: unauthenticated websocket upgrades only;
- `idle`: TCP connections that send nothing, held until the end (thousands: the service's
  descriptors), re-opened when the service closes them;
- `compare`: unauthenticated `GET /api/runs/RUN/compare-simulation` back to back (`--run-id`);
- `bigheader`: requests whose one header grows to 50 MB, sent as fast as the socket takes it.

Prints `ready` once the first `in_flight` attempts are all started, so the caller can measure
while the flood is at full strength. Refuses any address that is not loopback.

    python tests/hostile_clients.py http://127.0.0.1:PORT TOKEN --in-flight 2000 --seconds 10 \
        [--kind mixed|health|upgrade|idle|compare|bigheader] [--run-id N] [--nice 19]

`--nice 19`: a real attacker's CPU is another machine's; niced, the flood on this machine takes
only the CPU the service leaves, so what is measured is the service's own handling of it.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import json
import os
import resource
import sys
import time
from urllib.parse import urlsplit

import websockets

KINDS = ("ws", "ws", "foreign", "idle")  # half unauthenticated upgrades, a quarter each of the others
BIG_HEADER_BYTES = 50 * 1024 * 1024


async def _attempt(kind: str, host: str, port: int, token: str, until: float, counts: dict[str, int],
                   run_id: int = 1) -> None:
    url = f"ws://{host}:{port}/ws/telemetry"
    try:
        if kind in ("idle", "silent"):
            reader, writer = await asyncio.open_connection(host, port)
            if kind == "idle":
                writer.write(b"GET /ws/telemetry HTTP/1.1\r\nHost: 127.0.0.1\r\n")
                await writer.drain()
            try:  # held until the end, or until the service closes it
                await asyncio.wait_for(reader.read(1), max(0.0, until - time.monotonic()))
                counts["closed_by_service"] += 1
            except TimeoutError:
                counts["idle_held"] += 1
            writer.close()
            return
        if kind in ("health", "compare"):
            path = "/api/health" if kind == "health" else f"/api/runs/{run_id}/compare-simulation"
            reader, writer = await asyncio.open_connection(host, port)
            request = f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode()
            while time.monotonic() < until:
                writer.write(request)
                await writer.drain()
                if not await _read_response(reader):
                    counts["closed_by_service"] += 1
                    break
                counts["answered"] += 1
            writer.close()
            return
        if kind == "bigheader":
            reader, writer = await asyncio.open_connection(host, port)
            writer.write(f"GET /api/health HTTP/1.1\r\nHost: {host}:{port}\r\nX-Big: ".encode())
            chunk = b"a" * 65536
            sent = 0
            while sent < BIG_HEADER_BYTES and time.monotonic() < until:
                writer.write(chunk)
                await writer.drain()
                sent += len(chunk)
            counts["bigheader_bytes_sent"] += sent
            writer.close()
            return
        headers = {"Authorization": f"Bearer {token}", "Origin": "http://evil.example"} if kind == "foreign" else {}
        async with websockets.connect(url, additional_headers=headers, open_timeout=10):
            counts["accepted"] += 1  # must stay 0
    except websockets.InvalidStatus:
        counts["refused"] += 1
    except (OSError, TimeoutError, websockets.WebSocketException, asyncio.IncompleteReadError):
        counts["failed"] += 1


async def _read_response(reader: asyncio.StreamReader) -> bool:
    """One HTTP/1.1 response with a Content-Length; False when the service closed the connection."""
    head = await reader.readuntil(b"\r\n\r\n")
    length = 0
    for line in head.split(b"\r\n"):
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            length = int(value.strip())
    await reader.readexactly(length)
    return b"connection: close" not in head.lower()


async def flood(url: str, token: str, in_flight: int, seconds: float, kind: str = "mixed",
                run_id: int = 1) -> dict[str, int]:
    parts = urlsplit(url)
    host, port = parts.hostname or "", parts.port or 80
    if not ipaddress.ip_address(host).is_loopback:
        raise SystemExit(f"hostile_clients: {host} is not a loopback address")
    until = time.monotonic() + seconds
    counts = {"started": 0, "refused": 0, "accepted": 0, "failed": 0, "idle_held": 0, "answered": 0,
              "closed_by_service": 0, "bigheader_bytes_sent": 0}
    kinds = KINDS if kind == "mixed" else ("ws",) if kind == "upgrade" else ("silent",) if kind == "idle" else (kind,)

    async def worker(i: int, started: asyncio.Event) -> None:
        first = True
        while time.monotonic() < until:
            counts["started"] += 1
            task = asyncio.create_task(_attempt(kinds[i % len(kinds)], host, port, token, until, counts, run_id))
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
    p.add_argument("--kind", default="mixed", choices=("mixed", "health", "upgrade", "idle", "compare", "bigheader"))
    p.add_argument("--run-id", type=int, default=1, help="the run the compare flood asks about")
    a = p.parse_args()
    if a.nice:
        os.nice(a.nice)
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))  # thousands of sockets of its own
    counts = asyncio.run(flood(a.url, a.token, a.in_flight, a.seconds, a.kind, a.run_id))
    print(json.dumps(counts), flush=True)
    sys.exit(0)


if __name__ == "__main__":
    main()
