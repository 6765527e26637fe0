"""Load on a real `ppam serve` during a run: 50 websocket viewers of /ws/telemetry and 20 REST
pollers (GET /api/health and /api/runs, alternately, 5 requests/s each) for 60 s, all on
loopback from one asyncio loop in the test process. Judged from what the run stored:

- loop jitter p99 <= 500 us (the run's own loop figures);
- the recording is complete: the run ends `done` with samples == duration / period (a late
  tick is still a stored tick; the loop figures count them as `missed`);
- memory bounded: RSS of the web and controller processes sampled from /proc every 0.5 s,
  growth over the minute < 50 MB each and no climb in the second half (< 10 MB);
- every viewer kept receiving (>= 80 % of the 50 Hz stream) and no request failed.

Marked slow (make test runs it: ~75 s). Figures printed (`-s | grep FIGURE`) and recorded in
docs/reliability.md ("Load").
"""

from __future__ import annotations

import asyncio
import json
import os
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import websockets
from serve_process import TOKEN, start_serve, stop_serve, wait_status

AUTH = {"Authorization": f"Bearer {TOKEN}"}
VIEWERS, POLLERS, POLL_HZ = 50, 20, 5.0
LOAD_S = 60.0
RUN_S = LOAD_S + 4.0  # the run brackets the load: ~2 s before and after
PERIOD_S = 0.002
RSS_EVERY_S = 0.5
COMPRESSION = os.environ.get("PPAM_LOAD_DEFLATE") and "deflate" or None

pytestmark = pytest.mark.slow


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for {pid}")


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class RssSampler:
    def __init__(self, pids: dict[str, int]):
        self.pids, self.samples = pids, {name: [] for name in pids}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, daemon=True)

    def _main(self) -> None:
        t0 = time.monotonic()
        self.cpu0 = {name: cpu_s(pid) for name, pid in self.pids.items()}
        while not self._stop.wait(RSS_EVERY_S):
            for name, pid in self.pids.items():
                self.samples[name].append((time.monotonic() - t0, rss_mb(pid)))
        self.cpu = {name: (cpu_s(pid) - self.cpu0[name]) / (time.monotonic() - t0) for name, pid in self.pids.items()}

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


async def viewer(url: str, run_id: int, until: float, counts: list[int], i: int) -> None:
    marker = f'"kind": "telemetry", "run_id": {run_id},'  # cheap: the viewers must not load the CPUs
    async with websockets.connect(url, open_timeout=20, max_queue=64, compression=COMPRESSION,
                                  additional_headers=AUTH) as ws:
        while time.monotonic() < until:
            try:
                text = await asyncio.wait_for(ws.recv(), 2.0)
            except TimeoutError:
                continue
            if marker in text:
                counts[i] += 1
            elif counts[i] == 0 and i == 0:
                json.loads(text)  # the stream is JSON


async def poller(client: httpx.AsyncClient, until: float, latencies: list[float], errors: list[str], i: int) -> None:
    paths = ("/api/health", "/api/runs")
    n = i  # stagger
    next_t = time.monotonic() + (i / POLLERS) / POLL_HZ
    while time.monotonic() < until:
        await asyncio.sleep(max(0.0, next_t - time.monotonic()))
        next_t += 1.0 / POLL_HZ
        t0 = time.perf_counter()
        try:
            r = await client.get(paths[n % 2])
            if r.status_code != 200:
                errors.append(f"{paths[n % 2]} {r.status_code}")
        except httpx.HTTPError as exc:
            errors.append(f"{paths[n % 2]} {type(exc).__name__}")
        latencies.append(time.perf_counter() - t0)
        n += 1


async def load(url: str, run_id: int) -> tuple[list[int], list[float], list[str]]:
    ws_url = url.replace("http://", "ws://") + "/ws/telemetry"
    until = time.monotonic() + LOAD_S
    counts = [0] * VIEWERS
    latencies: list[float] = []
    errors: list[str] = []
    limits = httpx.Limits(max_connections=POLLERS, max_keepalive_connections=POLLERS)
    async with httpx.AsyncClient(base_url=url, timeout=10.0, limits=limits) as client:
        await asyncio.gather(*[viewer(ws_url, run_id, until, counts, i) for i in range(VIEWERS)],
                             *[poller(client, until, latencies, errors, i) for i in range(POLLERS)])
    return counts, latencies, errors


def test_50_viewers_and_20_pollers_for_60_s_during_a_run(tmp_path: Path) -> None:
    s = start_serve(tmp_path / "data")
    try:
        with httpx.Client(base_url=s.url, headers=AUTH, timeout=30.0) as op:
            h = op.get("/api/health").json()
            pids = {"web": h["web_pid"], "controller": h["controller_pid"], "clients": os.getpid()}
            r = op.post("/api/runs", json={"run": {"duration_s": RUN_S}})
            assert r.status_code == 201, r.text
            run_id = r.json()["id"]
            wait_status(op, run_id, ("running",))
            time.sleep(1.0)
            with RssSampler(pids) as rss:
                counts, latencies, errors = asyncio.run(load(s.url, run_id))
            viewers_after = op.get("/api/health").json()["telemetry"]["websocket_viewers"]
            run = wait_status(op, run_id, ("done", "aborted", "failed"), timeout_s=RUN_S + 30)
    finally:
        stop_serve(s)

    loop = run["loop"]
    expected = int(round(RUN_S / PERIOD_S))
    growth = {}
    for name, series in rss.samples.items():
        mb = np.array([v for _, v in series])
        half = len(mb) // 2
        growth[name] = (mb[0], mb.max(), mb.max() - mb[0], mb[half:].max() - mb[half])
    lat = np.array(latencies) * 1e3
    print(f"FIGURE load: {VIEWERS} viewers + {POLLERS} pollers x {POLL_HZ:g}/s for {LOAD_S:g} s; "
          f"run {run['status']}, samples {run['samples']}/{expected}, missed {loop['missed']}, "
          f"jitter p99 {loop['jitter_p99_s'] * 1e6:.0f} us, max {loop['jitter_max_s'] * 1e6:.0f} us; "
          f"telemetry per viewer min {min(counts)} median {int(np.median(counts))} "
          f"(of {int(LOAD_S * 50)} at 50 Hz); {len(latencies)} requests, {len(errors)} errors, "
          f"latency p50 {np.percentile(lat, 50):.1f} ms p99 {np.percentile(lat, 99):.1f} ms; "
          + "; ".join(f"RSS {n} {a:.0f} -> max {b:.0f} MB (+{g:.1f}, 2nd half +{g2:.1f})"
                      for n, (a, b, g, g2) in growth.items())
          + f"; viewers after {viewers_after}; CPU (cores) "
          + ", ".join(f"{n} {c:.2f}" for n, c in rss.cpu.items()))

    assert run["status"] == "done", run
    assert run["samples"] == expected and loop["ticks"] == expected
    assert loop["missed"] <= 0.001 * expected  # late ticks are still stored; 10 in 250 would trip "overrun"
    assert loop["jitter_p99_s"] <= 500e-6
    assert errors == []
    assert min(counts) >= 0.8 * LOAD_S * 50, counts
    for name, (_, _, g, g2) in growth.items():
        if name == "clients":
            continue
        assert g < 50.0 and g2 < 10.0, (name, growth[name])
