"""The web process under hostile use: figures for docs/reliability.md. Run with
`make bench`; skipped under `make test`, where tests/test_hostile_web.py checks the same paths
functionally (no timing or memory figure is asserted there).

- e-stop latency, quiet and while tests/hostile_clients.py keeps 2000 hostile connection attempts
  in flight on loopback (target <= 100 ms), on a kept-alive connection (a dashboard's) and on a
  fresh one per request;
- RSS growth of the web process during 8 parallel downloads of the largest allowed run
  (600 s at 1 ms = 600 000 ticks), for each of data.csv, data.mat and report.pdf
  (target <= 150 MB).
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from serve_process import AUTH, TOKEN, start_serve, stop_serve
from stored_runs import store_simulated_run

HOSTILE = Path(__file__).resolve().parents[1] / "hostile_clients.py"
ESTOP_TARGET_MS = 100.0
RSS_TARGET_MB = 150.0
PARALLEL = 8


def _skip_unless_bench(benchmark) -> None:
    if benchmark.disabled:
        pytest.skip("figures for `make bench` (tests/test_hostile_web.py covers this path functionally)")


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for {pid}")


def _ms(samples: list[float]) -> str:
    a = np.array(samples) * 1e3
    return f"p50 {np.percentile(a, 50):.1f} ms, p95 {np.percentile(a, 95):.1f} ms, max {a.max():.1f} ms (n={a.size})"


def _from_another_address(limits: httpx.Limits | None = None) -> httpx.HTTPTransport:
    return httpx.HTTPTransport(local_address="127.0.0.2", **({"limits": limits} if limits else {}))


def _estops(url: str, seconds: float) -> tuple[list[float], list[float]]:
    """E-stop round trips on a kept-alive connection and on a new TCP connection each."""
    kept, fresh = [], []
    no_reuse = httpx.Limits(max_keepalive_connections=0)
    # from 127.0.0.2: the flood from 127.0.0.1 holds that address's share of the connections
    # (server/web/bounded_http.py); what is measured is the web process's own handling of it
    with httpx.Client(base_url=url, headers=AUTH, timeout=60.0, transport=_from_another_address()) as op, \
            httpx.Client(base_url=url, headers=AUTH, timeout=60.0, limits=no_reuse,
                         transport=_from_another_address(no_reuse)) as each:
        op.get("/api/health")
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            t0 = time.perf_counter()
            assert op.post("/api/estop").status_code == 200
            kept.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            assert each.post("/api/estop").status_code == 200
            fresh.append(time.perf_counter() - t0)
            op.post("/api/reset")
            time.sleep(0.1)
    return kept, fresh


def test_bench_estop_latency_under_2000_hostile_connection_attempts(benchmark, tmp_path: Path) -> None:
    """Twice: the flood at nice 19 (on a real attack its CPU is another machine's: what is left
    is the service's own handling of 2000 attempts), then at normal priority (the flood also
    takes CPU from the service on this 2-core machine)."""
    _skip_unless_bench(benchmark)
    s = start_serve(tmp_path / "data")
    results = {}
    try:
        with httpx.Client(base_url=s.url, headers=AUTH) as op:
            op.post("/api/lease", json={"force": True})
        results["quiet"] = (*_estops(s.url, 3.0), None)
        for nice in (19, 0):
            flood = subprocess.Popen([sys.executable, str(HOSTILE), s.url, TOKEN, "--in-flight", "2000",
                                      "--seconds", "16", "--nice", str(nice)], stdout=subprocess.PIPE, text=True)
            assert flood.stdout is not None and flood.stdout.readline().strip() == "ready"
            kept, fresh = _estops(s.url, 12.0)
            counts = json.loads(flood.communicate(timeout=120)[0].strip().splitlines()[-1])
            results[f"flood nice {nice}"] = (kept, fresh, counts)
            assert counts["accepted"] == 0
            time.sleep(2.0)
        benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    finally:
        stop_serve(s)
    load = Path("/proc/loadavg").read_text().split()[0]
    for name, (kept, fresh, counts) in results.items():
        print(f"FIGURE estop {name} (2000 hostile attempts in flight; target <= {ESTOP_TARGET_MS:g} ms; "
              f"load average {load}): kept-alive {_ms(kept)}; new connection each {_ms(fresh)}"
              + (f"; flood {counts}" if counts else ""))
        benchmark.extra_info[f"{name} kept p50 ms"] = float(np.percentile(kept, 50) * 1e3)


class _RssSampler:
    def __init__(self, pid: int, every_s: float = 0.1):
        self.pid, self.every_s, self.peak = pid, every_s, 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, daemon=True)

    def _main(self) -> None:
        while not self._stop.wait(self.every_s):
            self.peak = max(self.peak, _rss_mb(self.pid))

    def __enter__(self) -> _RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


async def _parallel_downloads(url: str, path: str) -> list[int]:
    """Each download's size; 0 for one the service turned away at once (a PDF report beyond
    server/web/work_gate.py's 2 running + 4 waiting: 503 with Retry-After)."""
    async def one(c: httpx.AsyncClient) -> int:
        n = 0
        async with c.stream("GET", path) as r:
            if r.status_code == 503 and path.endswith(".pdf"):
                assert int(r.headers["retry-after"]) >= 1
                return 0
            assert r.status_code == 200
            async for part in r.aiter_bytes():
                n += len(part)
        return n

    async with httpx.AsyncClient(base_url=url, timeout=1800.0, headers=AUTH) as c:
        return await asyncio.gather(*[one(c) for _ in range(PARALLEL)])


def test_bench_8_parallel_downloads_of_a_600_s_1_ms_run(benchmark, tmp_path: Path) -> None:
    _skip_unless_bench(benchmark)
    data = tmp_path / "data"
    data.mkdir()
    run_id = store_simulated_run(data, 600.0, 0.001)
    s = start_serve(data)
    figures = {}
    try:
        web = httpx.get(s.url + "/api/health").json()["web_pid"]
        for name in ("data.csv", "data.mat", "report.pdf"):
            base = _rss_mb(web)
            t0 = time.perf_counter()
            with _RssSampler(web) as rss:
                sizes = asyncio.run(_parallel_downloads(s.url, f"/api/runs/{run_id}/{name}"))
            served = [n for n in sizes if n]
            figures[name] = (base, rss.peak, rss.peak - base, time.perf_counter() - t0, served[0], len(served))
            assert len(set(served)) == 1
        benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    finally:
        stop_serve(s)
    for name, (base, peak, growth, wall, size, answered) in figures.items():
        print(f"FIGURE {PARALLEL} parallel {name} of a 600 s run at 1 ms ({size / 1e6:.0f} MB each, {answered} served): "
              f"web RSS {base:.0f} -> peak {peak:.0f} MB (+{growth:.0f}; target <= {RSS_TARGET_MB:g}), {wall:.0f} s")
        benchmark.extra_info[f"{name}_rss_growth_mb"] = growth
