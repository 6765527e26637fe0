"""Study speed (issue 3): the full p_s sweep of Figure 4.8 as a user runs it, process start to exit.

`ppam study sweep --frequencies 1.5,1.6,1.75,2,2.25 --ps-range 6:52:1` is 235 simulations of
6 s; the target is <= 20 s wall on a 2-core machine. Run with `make bench`; the figure goes to
docs/performance.md. Under `make test` (benchmarks disabled) it runs once and still checks it.
"""

import json
import subprocess
import sys
import time

SWEEP = [
    sys.executable, "-m", "server.cli.main", "study", "sweep",
    "--frequencies", "1.5,1.6,1.75,2,2.25", "--ps-range", "6:52:1", "--json",
]
TARGET_S = 20.0


def test_bench_full_sweep_cli_within_20_s(benchmark, tmp_path):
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
