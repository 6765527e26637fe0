"""Study speed (issues 3 and 12): the p_s sweep of Figure 4.8 as a user runs it, process start to exit.

`ppam study sweep --frequencies 1.5,1.6,1.75,2,2.25 --ps-range 6:52:1` is 235 simulations of
6 s; the target is <= 4 s wall on a 2-core machine (issue 12; issue 3 asked for 20 s). A sweep of
one run must cost at most 1.3x `ppam simulate` of the same run (no pool start-up for one task).
Run with `make bench` (once: the machine is shared); the figures go to docs/performance.md.
"""

import json
import subprocess
import sys
import time

SWEEP = [
    sys.executable, "-m", "server.cli.main", "study", "sweep",
    "--frequencies", "1.5,1.6,1.75,2,2.25", "--ps-range", "6:52:1", "--json",
]
ONE_RUN = ["--set", "trajectory.frequency_hz=2", "--set", "controller.ps_nm=20"]


def _wall(cmd: list[str]) -> tuple[float, dict]:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return time.perf_counter() - t0, json.loads(done.stdout)


def test_bench_full_sweep_cli(figure, tmp_path):
    wall_s, doc = _wall([*SWEEP, "--out", str(tmp_path)])
    assert sum(len(f["rows"]) for f in doc["frequencies"]) == 235
    assert (tmp_path / "fig_4_8_sweep.png").exists()
    figure("full p_s sweep (235 x 6 s), process start to exit", wall_s, "s", at_most=4.0)


def test_bench_one_run_sweep_against_simulate(figure):
    simulate = [sys.executable, "-m", "server.cli.main", "simulate", "--json", *ONE_RUN]
    sweep = [sys.executable, "-m", "server.cli.main", "study", "sweep", "--frequencies", "2", "--ps-range", "20:20:1", "--json"]
    sim_s, sim_doc = _wall(simulate)
    sweep_s, sweep_doc = _wall(sweep)
    # the same run: the sweep's row is the simulation's total (same config, same kernel)
    assert sweep_doc["frequencies"][0]["rows"][0]["exergy_in_j"] == sim_doc["energy"]["per_period"]["exergy_in_j"]["total"]
    figure("one-run sweep / ppam simulate of the same run (wall)", sweep_s / sim_s, "x", at_most=1.3)
