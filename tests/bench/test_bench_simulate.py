"""Simulator speed: one 6 s, 2 Hz experiment on one core after warm-up (pytest-benchmark,
20 rounds), and a warm `ppam simulate` process start; the longest an asyncio loop in the same
process waits while another thread simulates a 600 s run (the web process's comparison with the
simulation; target <= 50 ms, the deadman trips at 250 ms). Run with `make bench`; figures go to
docs/performance.md."""

import asyncio
import statistics
import subprocess
import sys
import threading
import time

from ppam_core.config import load_config
from ppam_core.simulate import simulate


def test_bench_simulate_6_s_experiment(benchmark, figure):
    cfg = load_config()
    simulate(cfg)  # warm-up: compile or load the cached kernels
    result = benchmark.pedantic(simulate, args=(cfg,), rounds=20, iterations=1)
    assert result.energy.periods == 8.0
    if benchmark.stats is not None:  # None under --benchmark-disable
        median_s = benchmark.stats.stats.median
        figure("one 6 s experiment, warm, one core (median)", median_s * 1e3, "ms", at_most=50)
        figure("simulator speed: real-time factor", cfg.run.duration_s / median_s, "x", at_least=120)


def test_bench_warm_cli_start(figure):
    cmd = [sys.executable, "-m", "server.cli.launch", "simulate", "--json"]
    subprocess.run(cmd, check=True, capture_output=True)  # populate the JIT cache
    walls = []
    for _ in range(5):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        walls.append(time.perf_counter() - t0)
    figure("warm `ppam simulate --json`, start to exit (median of 5)", statistics.median(walls), "s", at_most=2)


def test_bench_event_loop_while_a_600_s_run_simulates(figure):
    cfg = load_config(sets=["run.duration_s=600"])
    simulate(load_config(sets=["run.duration_s=3"]))  # loaded, not compiled, in the measurement

    async def longest_gap_s() -> float:
        done = threading.Event()
        threading.Thread(target=lambda: (simulate(cfg), done.set())).start()
        worst, last = 0.0, time.perf_counter()
        while not done.is_set():
            await asyncio.sleep(0.005)
            now = time.perf_counter()
            worst, last = max(worst, now - last), now
        return worst

    figure("asyncio loop beside a 600 s simulation in another thread: longest wait", asyncio.run(longest_gap_s()) * 1e3,
           "ms", at_most=50)
