"""Study speed (issue 3): the full p_s sweep of Figure 4.8 as a user runs it, process start to exit.

`ppam study sweep --frequencies 1.5,1.6,1.75,2,2.25 --ps-range 6:52:1` is 235 simulations of
6 s; the target is <= 20 s wall on a 2-core machine. Run with `make bench` (once: the machine
is shared); the figure goes to docs/performance.md.
"""

import json
import subprocess
import sys
import time

SWEEP = [
    sys.executable, "-m", "server.cli.main", "study", "sweep",
    "--frequencies", "1.5,1.6,1.75,2,2.25", "--ps-range", "6:52:1", "--json",
]


def test_bench_full_sweep_cli(figure, tmp_path):
    t0 = time.perf_counter()
    done = subprocess.run([*SWEEP, "--out", str(tmp_path)], check=True, capture_output=True, text=True)
    wall_s = time.perf_counter() - t0
    doc = json.loads(done.stdout)
    assert sum(len(f["rows"]) for f in doc["frequencies"]) == 235
    assert (tmp_path / "fig_4_8_sweep.png").exists()
    figure("full p_s sweep (235 x 6 s), process start to exit", wall_s, "s", at_most=20)
