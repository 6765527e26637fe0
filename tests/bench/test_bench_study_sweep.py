"""Study speed: the p_s sweep of Figure 4.8 as a user runs it, process start to exit.

`ppam study sweep --frequencies 1.5,1.6,1.75,2,2.25 --ps-range 6:52:1` is 235 simulations of
6 s; the target is <= 4 s wall on a 2-core machine. A sweep of
one run must cost at most 1.3x `ppam simulate` of the same run (no pool start-up for one task).
Each figure is a median of a few rounds; the CPU seconds (the process and its workers) are
printed beside the wall time, because on a shared host the wall clock measures the other
tenants as much as us. Run with `make bench`; the figures go to docs/performance.md.
"""

import json
import os
import resource
import statistics
import subprocess
import sys
import time

SWEEP = [
    sys.executable, "-m", "server.cli.launch", "study", "sweep",
    "--frequencies", "1.5,1.6,1.75,2,2.25", "--ps-range", "6:52:1", "--json",
]
ONE_RUN = ["--set", "trajectory.frequency_hz=2", "--set", "controller.ps_nm=20"]
SWEEP_ROUNDS = 3
RATIO_ROUNDS = 5


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _run(cmd: list[str]) -> tuple[float, float, dict]:
    """(wall s, CPU s of the process and its workers, its JSON document)."""
    c0, t0 = _children_cpu_s(), time.perf_counter()
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return time.perf_counter() - t0, _children_cpu_s() - c0, json.loads(done.stdout)


def test_bench_full_sweep_cli(figure, tmp_path):
    load = os.getloadavg()[0]
    runs = [_run([*SWEEP, "--out", str(tmp_path / str(i))]) for i in range(SWEEP_ROUNDS)]
    doc = runs[0][2]
    assert sum(len(f["rows"]) for f in doc["frequencies"]) == 235
    assert all(r[2] == doc for r in runs)  # the same result every round, whatever the scheduling
    assert (tmp_path / "0" / "fig_4_8_sweep.png").exists()
    figure(f"full p_s sweep (235 x 6 s), start to exit, median of {SWEEP_ROUNDS}", statistics.median(r[0] for r in runs),
           "s", at_most=4.0)
    figure("same: CPU of the process and its workers (median)", statistics.median(r[1] for r in runs), "s")
    figure("same: host load average (1 min) before", load, "")


def test_bench_one_run_sweep_against_simulate(figure):
    simulate = [sys.executable, "-m", "server.cli.launch", "simulate", "--json", *ONE_RUN]
    sweep = [sys.executable, "-m", "server.cli.launch", "study", "sweep", "--frequencies", "2", "--ps-range", "20:20:1", "--json"]
    sims, sweeps = [], []
    for _ in range(RATIO_ROUNDS):  # alternated, so that a change in the host's load hits both alike
        sims.append(_run(simulate))
        sweeps.append(_run(sweep))
    # the same run: the sweep's row is the simulation's total (same config, same kernel)
    assert sweeps[0][2]["frequencies"][0]["rows"][0]["exergy_in_j"] == sims[0][2]["energy"]["per_period"]["exergy_in_j"]["total"]
    sim_s = statistics.median(r[0] for r in sims)
    sweep_s = statistics.median(r[0] for r in sweeps)
    figure(f"one-run sweep / ppam simulate of the same run (wall, medians of {RATIO_ROUNDS})", sweep_s / sim_s, "x",
           at_most=1.3)
    figure("same: ppam simulate alone (median wall)", sim_s, "s")
