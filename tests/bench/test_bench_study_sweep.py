"""Study speed (issues 3 and 12): the p_s sweep of Figure 4.8 as a user runs it, process start to exit.

`ppam study sweep --frequencies 1.5,1.6,1.75,2,2.25 --ps-range 6:52:1` is 235 simulations of
6 s; the target is <= 4 s wall on a 2-core machine (issue 12; issue 3 asked for 20 s). A sweep of
one run must cost at most 1.3x `ppam simulate` of the same run (no pool start-up for one task).
Run with `make bench`; the figures go to docs/performance.md. Under `make test` (benchmarks
disabled) they run once and only the outputs are checked.
"""

import json
import subprocess
import sys
import time

SWEEP = [
    sys.executable, "-m", "server.cli.main", "study", "sweep",
    "--frequencies", "1.5,1.6,1.75,2,2.25", "--ps-range", "6:52:1", "--json",
]
TARGET_S = 4.0
ONE_RUN_RATIO = 1.3
ONE_RUN = ["--set", "trajectory.frequency_hz=2", "--set", "controller.ps_nm=20"]


def test_bench_full_sweep_cli_within_4_s(benchmark, tmp_path):
    walls: list[float] = []

    def once() -> dict:
        t0 = time.perf_counter()
        done = subprocess.run([*SWEEP, "--out", str(tmp_path)], check=True, capture_output=True, text=True)
        walls.append(time.perf_counter() - t0)
        return json.loads(done.stdout)

    doc = benchmark.pedantic(once, rounds=3, iterations=1)
    assert sum(len(f["rows"]) for f in doc["frequencies"]) == 235
    assert (tmp_path / "fig_4_8_sweep.png").exists()
    if not benchmark.disabled:  # the wall-time target is judged by `make bench` only
        assert min(walls) <= TARGET_S, f"sweep took {min(walls):.1f} s wall"


def _wall(cmd: list[str]) -> tuple[float, dict]:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return time.perf_counter() - t0, json.loads(done.stdout)


def test_bench_one_run_sweep_costs_at_most_1_3_simulate(benchmark):
    simulate = [sys.executable, "-m", "server.cli.main", "simulate", "--json", *ONE_RUN]
    sweep = [sys.executable, "-m", "server.cli.main", "study", "sweep", "--frequencies", "2", "--ps-range", "20:20:1", "--json"]
    ratios: list[float] = []

    def once() -> None:
        sim_s, sim_doc = _wall(simulate)
        sweep_s, sweep_doc = _wall(sweep)
        row = sweep_doc["frequencies"][0]["rows"][0]
        # the same run: the sweep's row is the simulation's total (same config, same kernel)
        assert row["exergy_in_j"] == sim_doc["energy"]["per_period"]["exergy_in_j"]["total"]
        ratios.append(sweep_s / sim_s)
        print(f"simulate {sim_s:.2f} s, one-run sweep {sweep_s:.2f} s, ratio {sweep_s / sim_s:.2f}")

    benchmark.pedantic(once, rounds=3, iterations=1)
    if not benchmark.disabled:
        assert min(ratios) <= ONE_RUN_RATIO, f"one-run sweep / simulate = {min(ratios):.2f}"
