"""The e-stop path of its own, the deadman and SIGTERM, measured (`make bench`; skipped under
`make test`, where tests/test_estop_path.py and tests/test_web_bounds.py check the same paths
functionally). Figures for docs/reliability.md ("The web process unwell") and docs/performance.md.

- e-stop to rig tripped through `estop_url` (the answer of a POST on a fresh connection, bearer
  token) and through the dashboard's button (the page's pointerdown, as it records it, to the
  trip record's wall time: Playwright's own actionability checks before the click are not the
  rig's),
  quiet and under each flood of tests/hostile_clients.py at its full size, at normal priority:
  2000 keep-alive health requests, 2000 websocket upgrades, 19 000 idle connections (this
  machine's descriptor limit is 20 000, the flood's own included), 16 unauthenticated
  compare-simulation clients, 20 requests each growing a 50 MB header;
  target p95 <= 100 ms, max <= 250 ms;
- a frozen web process (SIGSTOP) to the rig safe during a run, at the default deadman
  (0.25 s): target <= 300 ms;
- SIGTERM of `ppam serve` to the rig safe during a run, with an upload still arriving (uvicorn waits for it): <= 100 ms.

Between e-stops the bench resets from 127.0.0.2: a flood from 127.0.0.1 fills that address's
share of the web process's connections (server/web/bounded_http.py), never the listener.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import numpy as np
import pytest
from browser_session import log_in
from serve_process import AUTH, TOKEN, Served, slow_upload, start_serve, stop_serve
from stored_runs import store_simulated_run

HOSTILE = Path(__file__).resolve().parents[1] / "hostile_clients.py"
P95_MS, MAX_MS = 100.0, 250.0
FROZEN_MS, SIGTERM_MS = 300.0, 100.0
FLOODS = (  # (label, kind, in flight)
    ("quiet", None, 0),
    ("2000 keep-alive health", "health", 2000),
    ("2000 websocket upgrades", "upgrade", 2000),
    ("19000 idle connections", "idle", 19000),
    ("16 compare-simulation clients", "compare", 16),
    ("20 x 50 MB headers", "bigheader", 20),
)
API_SAMPLES, BUTTON_SAMPLES = 30, 10


def _skip_unless_bench(benchmark) -> None:
    if benchmark.disabled:
        pytest.skip("figures for `make bench` (tests/test_estop_path.py covers this path functionally)")


def _state(served: Served) -> dict:
    return httpx.get(served.estop_url.replace("/estop", "/state"), timeout=5.0).json()


def _reset(operator: httpx.Client) -> None:
    deadline = time.monotonic() + 30
    while True:
        try:
            operator.post("/api/lease", json={"force": True})
            if operator.post("/api/reset").status_code == 200:
                return
        except httpx.HTTPError:
            pass
        assert time.monotonic() < deadline, "no reset within 30 s"
        time.sleep(0.1)


def _flood(served: Served, kind: str, in_flight: int, run_id: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, str(HOSTILE), served.url, TOKEN, "--in-flight", str(in_flight),
                             "--seconds", "600", "--kind", kind, "--run-id", str(run_id)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    deadline = time.monotonic() + 120
    while proc.stdout.readline().strip() != "ready":
        assert proc.poll() is None and time.monotonic() < deadline, "the flood did not start"
    time.sleep(2.0)  # at full strength
    return proc


def _post_estop(url: str) -> tuple[float, bytes]:
    """One POST on a fresh TCP connection, as a script's curl would: seconds from connect to the
    whole answer (an httpx.Client alone takes ~35 ms to build here: not the e-stop's time)."""
    parts = urlsplit(url)
    request = (f"POST {parts.path} HTTP/1.1\r\nHost: {parts.netloc}\r\nAuthorization: Bearer {TOKEN}\r\n"
               "Content-Length: 0\r\n\r\n").encode()
    t0 = time.perf_counter()
    with socket.create_connection((parts.hostname, parts.port), timeout=30.0) as sock:
        sock.sendall(request)
        answer = b""
        while chunk := sock.recv(65536):
            answer += chunk
    return time.perf_counter() - t0, answer


def _api_estops(served: Served, operator: httpx.Client) -> list[float]:
    out = []
    for _ in range(API_SAMPLES):
        elapsed, answer = _post_estop(served.estop_url)
        out.append(elapsed)
        assert answer.startswith(b"HTTP/1.1 200") and b'"tripped"' in answer, answer[:200]
        _reset(operator)
        time.sleep(0.05)
    return out


def _button_estops(served: Served, page, operator: httpx.Client) -> list[float]:
    out = []
    button = page.get_by_role("button", name="EMERGENCY STOP")
    for _ in range(BUTTON_SAMPLES):
        button.click()
        deadline = time.monotonic() + 10
        while (st := _state(served))["state"] != "tripped":
            assert time.monotonic() < deadline, page.locator("#ppam-estop-said").text_content()
            time.sleep(0.005)
        pressed_s = float(button.get_attribute("data-pressed-at")) / 1e3  # the page's own press time
        out.append(st["trip"]["wall_time_s"] - pressed_s)
        _reset(operator)
        time.sleep(0.2)
    return out


def _figures(figure, label: str, samples: list[float]) -> None:
    a = np.array(samples) * 1e3
    figure(f"e-stop {label}: p95", float(np.percentile(a, 95)), "ms", at_most=P95_MS)
    figure(f"e-stop {label}: max", float(a.max()), "ms", at_most=MAX_MS)


def test_bench_estop_under_each_flood(benchmark, figure, browser, tmp_path: Path) -> None:
    _skip_unless_bench(benchmark)
    data = tmp_path / "data"
    run_id = store_simulated_run(data, 4.0, 0.002)  # what the compare flood asks about
    served = start_serve(data, deadman_s=None)
    operator = httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0,
                            transport=httpx.HTTPTransport(local_address="127.0.0.2"))
    page = log_in(browser, served.url, "Bench", {"width": 1366, "height": 768})
    try:
        for label, kind, in_flight in FLOODS:
            flood = _flood(served, kind, in_flight, run_id) if kind else None
            try:
                _figures(figure, f"{label}, API", _api_estops(served, operator))
                _figures(figure, f"{label}, button", _button_estops(served, page, operator))
                rss = _rss_mb(served.proc.pid)
                figure(f"web process RSS under {label}", rss, "MB")
            finally:
                if flood is not None:
                    flood.kill()
                    flood.wait(30)
            time.sleep(3.0)  # the service sheds the flood's connections
        log_mb = served.log_path.stat().st_size / 1e6
        figure("service log after every flood", log_mb, "MB", at_most=5.0)
    finally:
        page.context.close()
        operator.close()
        stop_serve(served)


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _start_run(served: Served) -> None:
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as c:
        _reset(c)
        assert c.post("/api/runs", json={"run": {"duration_s": 30.0}}).status_code == 201
        deadline = time.monotonic() + 30
        while _state(served)["activity"] != "run":
            assert time.monotonic() < deadline
            time.sleep(0.02)
        time.sleep(1.0)


def test_bench_frozen_web_process_to_rig_safe(benchmark, figure, tmp_path: Path) -> None:
    _skip_unless_bench(benchmark)
    served = start_serve(tmp_path / "data", deadman_s=None)
    delays = []
    try:
        for _ in range(5):
            _start_run(served)
            t0 = time.time()
            os.kill(served.proc.pid, signal.SIGSTOP)
            try:
                deadline = time.monotonic() + 10
                while (st := _state(served))["state"] != "tripped":
                    assert time.monotonic() < deadline
                    time.sleep(0.01)
            finally:
                os.kill(served.proc.pid, signal.SIGCONT)
            assert st["trip"]["reason"] == "web_lost"
            delays.append(st["trip"]["wall_time_s"] - t0)
    finally:
        stop_serve(served)
    figure("frozen web process (SIGSTOP) to rig safe: max of 5", max(delays) * 1e3, "ms", at_most=FROZEN_MS)


def test_bench_sigterm_to_rig_safe(benchmark, figure, tmp_path: Path) -> None:
    _skip_unless_bench(benchmark)
    delays = []
    for i in range(3):
        served = start_serve(tmp_path / f"data{i}")
        try:
            _start_run(served)
            with slow_upload(served):
                t0 = time.time()
                served.proc.send_signal(signal.SIGTERM)
                deadline = time.monotonic() + 5
                while (st := _state(served))["state"] != "tripped":
                    assert time.monotonic() < deadline
                    time.sleep(0.005)
            assert st["trip"]["reason"] == "shutdown"
            delays.append(st["trip"]["wall_time_s"] - t0)
            served.proc.wait(30)
        finally:
            stop_serve(served)
    figure("SIGTERM of ppam serve to rig safe: max of 3", max(delays) * 1e3, "ms", at_most=SIGTERM_MS)
