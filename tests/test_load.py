"""Load on a real `ppam serve` during a run: 50 websocket viewers of /ws/telemetry and 20 REST
pollers (GET /api/health and /api/runs, alternately, 5 requests/s each), all on loopback from
one asyncio loop in the test process. What must hold on any host, judged from what the run
stored:

- the recording is complete: the run ends `done` with samples == duration / period (a late
  tick is still a stored tick; the loop figures count them as `missed`);
- memory bounded: RSS of the web and rig processes sampled from /proc every 0.5 s,
  growth < 50 MB each and no climb in the second half (< 10 MB);
- every viewer received telemetry and no request failed.

make test loads the shared `served` for 10 s; tests/bench/test_bench_load.py runs the same
scenario for 60 s on its own server and judges the timing figures (loop jitter p99 <= 500 us,
missed <= 0.1 %, >= 80 % of the 50 Hz stream per viewer) against their targets. Figures printed
(`-s | grep FIGURE`); docs/reliability.md ("Load"), docs/performance.md.
"""

from __future__ import annotations

import asyncio
import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
import websockets
from serve_process import TOKEN, Served, wait_status

AUTH = {"Authorization": f"Bearer {TOKEN}"}
VIEWERS, POLLERS, POLL_HZ = 50, 20, 5.0
LOAD_S = 10.0  # make test; the bench: 60 s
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
    # no client keepalive pings: on a loaded host a starved client loop would close its own
    # connection (1011 "keepalive ping timeout"), which says nothing about the server
    async with websockets.connect(url, open_timeout=60, max_queue=64, compression=COMPRESSION,
                                  additional_headers=AUTH, ping_interval=None) as ws:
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


async def load(url: str, run_id: int, load_s: float) -> tuple[list[int], list[float], list[str]]:
    ws_url = url.replace("http://", "ws://") + "/ws/telemetry"
    until = time.monotonic() + load_s
    counts = [0] * VIEWERS
    latencies: list[float] = []
    errors: list[str] = []
    limits = httpx.Limits(max_connections=POLLERS, max_keepalive_connections=POLLERS)
    async with httpx.AsyncClient(base_url=url, timeout=10.0, limits=limits) as client:
        await asyncio.gather(*[viewer(ws_url, run_id, until, counts, i) for i in range(VIEWERS)],
                             *[poller(client, until, latencies, errors, i) for i in range(POLLERS)])
    return counts, latencies, errors


@dataclass
class LoadOutcome:
    load_s: float
    run: dict
    expected_samples: int
    counts: list[int]  # run telemetry messages received, per viewer
    latencies_s: list[float]
    errors: list[str]
    growth_mb: dict[str, tuple[float, float, float, float]]  # first, max, growth, growth in the 2nd half
    cpu_cores: dict[str, float]
    viewers_after: int

    def figure(self) -> str:
        loop, lat = self.run["loop"], np.array(self.latencies_s) * 1e3
        return (f"FIGURE load: {VIEWERS} viewers + {POLLERS} pollers x {POLL_HZ:g}/s for {self.load_s:g} s; "
                f"run {self.run['status']}, samples {self.run['samples']}/{self.expected_samples}, "
                f"missed {loop['missed']}, jitter p99 {loop['jitter_p99_s'] * 1e6:.0f} us, "
                f"max {loop['jitter_max_s'] * 1e6:.0f} us; telemetry per viewer min {min(self.counts)} "
                f"median {int(np.median(self.counts))} (of {int(self.load_s * 50)} at 50 Hz); "
                f"{len(self.latencies_s)} requests, {len(self.errors)} errors, "
                f"latency p50 {np.percentile(lat, 50):.1f} ms p99 {np.percentile(lat, 99):.1f} ms; "
                + "; ".join(f"RSS {n} {a:.0f} -> max {b:.0f} MB (+{g:.1f}, 2nd half +{g2:.1f})"
                            for n, (a, b, g, g2) in self.growth_mb.items())
                + f"; viewers after {self.viewers_after}; CPU (cores) "
                + ", ".join(f"{n} {c:.2f}" for n, c in self.cpu_cores.items()))


def load_during_a_run(served: Served, load_s: float) -> LoadOutcome:
    """A run bracketing `load_s` of viewers and pollers; its functional guarantees asserted."""
    run_s = load_s + 4.0  # the run brackets the load: ~2 s before and after
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as op:
        op.post("/api/lease", json={"force": True})
        op.post("/api/reset")
        h = op.get("/api/health").json()
        pids = {"web": h["web_pid"], "controller": h["controller_pid"], "clients": os.getpid()}
        r = op.post("/api/runs", json={"run": {"duration_s": run_s}, "energy": {"start_s": 2.0}})
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        wait_status(op, run_id, ("running",))
        time.sleep(1.0)
        with RssSampler(pids) as rss:
            counts, latencies, errors = asyncio.run(load(served.url, run_id, load_s))
        viewers_after = op.get("/api/health").json()["telemetry"]["websocket_viewers"]
        run = wait_status(op, run_id, ("done", "aborted", "failed"), timeout_s=run_s + 120)
    growth = {}
    for name, series in rss.samples.items():
        mb = np.array([v for _, v in series])
        half = len(mb) // 2
        growth[name] = (mb[0], mb.max(), mb.max() - mb[0], mb[half:].max() - mb[half])
    out = LoadOutcome(load_s, run, int(round(run_s / PERIOD_S)), counts, latencies, errors, growth, rss.cpu,
                      viewers_after)
    # what must hold on any host: the run completes with every tick stored (a late tick is still
    # a stored tick; the simulated rig never trips on it), no request fails, every viewer gets
    # telemetry, and memory stays bounded
    assert run["status"] == "done", run
    assert run["samples"] == out.expected_samples and run["loop"]["ticks"] == out.expected_samples
    assert errors == []
    assert min(counts) > 0, counts
    for name, (_, _, g, g2) in growth.items():
        if name != "clients":
            assert g < 50.0 and g2 < 10.0, (name, growth[name])
    return out


def test_50_viewers_and_20_pollers_during_a_run(served: Served) -> None:
    print(load_during_a_run(served, LOAD_S).figure())
