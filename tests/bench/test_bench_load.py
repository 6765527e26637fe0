"""The loop under load (the scenario of tests/test_load.py for 60 s instead of 15): 50
websocket viewers and 20 REST pollers during a 64 s run at 2 ms on the session's `ppam serve`.
Its functional guarantees are asserted by the scenario; the timing figures are judged here.
docs/performance.md, docs/reliability.md ("Load")."""

import numpy as np
from test_load import load_during_a_run

LOAD_S = 60.0


def test_bench_loop_with_50_viewers_and_20_pollers_for_60_s(served, figure):
    out = load_during_a_run(served, LOAD_S)
    print(out.figure())
    loop = out.run["loop"]
    figure("rig loop 2 ms, 50 viewers + 20 pollers: jitter p99", loop["jitter_p99_s"] * 1e6, "us", at_most=500)
    figure("rig loop 2 ms, 50 viewers + 20 pollers: jitter max", loop["jitter_max_s"] * 1e6, "us")
    figure("rig loop 2 ms, 50 viewers + 20 pollers: missed deadlines", 100 * loop["missed_fraction"], "%",
           at_most=0.1)
    figure("telemetry per viewer, least (share of 50 Hz)", 100 * min(out.counts) / (LOAD_S * 50), "%", at_least=80)
    lat_ms = np.array(out.latencies_s) * 1e3
    figure("REST latency under load p50", float(np.percentile(lat_ms, 50)), "ms")
    figure("REST latency under load p99", float(np.percentile(lat_ms, 99)), "ms")
