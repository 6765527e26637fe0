"""Simulator speed (issue 2): one 6 s, 2 Hz experiment on one core after warm-up, and a warm
`ppam simulate` process start. Run with `make bench`; figures go to docs/performance.md."""

import subprocess
import sys
import time

from ppam_core.config import load_config
from ppam_core.simulate import simulate


def test_bench_simulate_6_s_experiment(benchmark):
    cfg = load_config()
    simulate(cfg)  # warm-up: compile or load the cached kernels
    result = benchmark.pedantic(simulate, args=(cfg,), rounds=20, iterations=1)
    if benchmark.stats is not None:  # None under --benchmark-disable (make test runs it once)
        benchmark.extra_info["real_time_factor"] = cfg.run.duration_s / benchmark.stats.stats.median
    assert result.energy.periods == 8.0


def test_bench_warm_cli_start(benchmark):
    cmd = [sys.executable, "-m", "server.cli.main", "simulate", "--json"]
    subprocess.run(cmd, check=True, capture_output=True)  # populate the JIT cache

    def once():
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        return time.perf_counter() - t0

    benchmark.pedantic(once, rounds=5, iterations=1)
