"""What a resting `ppam serve` on the simulated rig costs with no browser open: the web process
and its rig process (the idle monitor at `SimRig.idle_period_s`, idle telemetry at 10 Hz, uvicorn's
own 10 Hz tick). A lab leaves the service running between experiments, and on a small VM every
wake-up costs far more CPU than the work it does. docs/performance.md ("An idle service")."""

import time

import httpx
from serve_process import AUTH, start_serve, stop_serve
from test_load import cpu_s

WINDOW_S = 20.0


def test_bench_idle_service_without_a_browser(tmp_path, figure):
    s = start_serve(tmp_path / "data")
    try:
        with httpx.Client(base_url=s.url, headers=AUTH, timeout=30.0) as c:
            rig_pid = c.get("/api/health").json()["controller_pid"]
        time.sleep(3.0)  # past the start-up's own work
        web0, rig0, t0 = cpu_s(s.proc.pid), cpu_s(rig_pid), time.monotonic()
        time.sleep(WINDOW_S)
        web1, rig1, t1 = cpu_s(s.proc.pid), cpu_s(rig_pid), time.monotonic()
    finally:
        stop_serve(s)
    span = t1 - t0
    figure("idle ppam serve, web process (no browser)", 100 * (web1 - web0) / span, "% core")
    figure("idle ppam serve, rig process (simulated rig)", 100 * (rig1 - rig0) / span, "% core")
    figure("idle ppam serve, both processes", 100 * (web1 - web0 + rig1 - rig0) / span, "% core", at_most=3.0)
