"""A new student's first experiment: with an empty JIT cache every kernel compiles, and none of
that may happen inside the real-time loop (a compile there stalls it and trips the watchdog)."""

import json
import os
import subprocess
import sys


def test_first_run_with_an_empty_jit_cache_completes_without_a_trip(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"), PPAM_DATA=str(tmp_path / "data"))
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", "run", "--json", "--set", "run.duration_s=0.5", "--set", "energy.start_s=0.1"],
        env=env, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["loop"]["ticks"] == 250
    assert any((tmp_path / "numba-cache").rglob("*.nbc"))  # it really compiled from scratch
