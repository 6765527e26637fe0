"""`ppam study closed-loop` (server/studies/closed_loop.py): the rig measurements of the closed
loop — a grid and a tune series on a hidden truth, unpaced — find the truth rig's optimum, not
the nominal model's; the study refuses to start without its truth. The whole study's run (with
the identification, ~minutes) is docs/results/closed-loop/."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from test_series import TRUTH

from ppam_core.config import build_config
from ppam_core.studies.sweep import argmin_ps, run_sweep
from server.studies.closed_loop import measure_on_rig

BASE = build_config({"run": {"duration_s": 4.0}, "energy": {"start_s": 2.0}})


def test_the_rig_series_find_the_truth_rigs_optimum_where_the_nominal_model_is_a_step_off(tmp_path: Path) -> None:
    grid = [30.0, 34.0, 38.0, 42.0, 46.0]
    grid_id, tune_id, grid_best, tune_best = measure_on_rig(TRUTH, BASE, tmp_path, [2.0], grid)
    assert grid_id != tune_id
    nominal = argmin_ps(run_sweep(BASE, [2.0], grid).frequencies[0].rows, "exergy_in_j")
    rig_ps, _ = grid_best[2.0]
    assert rig_ps - nominal >= 4.0  # the truth (more mass, a weak exhaust) wants a stiffer joint
    tune_ps, tune_j, tune_runs = tune_best[2.0]
    assert abs(tune_ps - rig_ps) <= 4.0 and tune_runs <= 12


def test_the_closed_loop_study_needs_its_truth_and_an_out_dir(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "server.cli.launch", "study", "closed-loop", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "needs --truth TRUTH.toml" in proc.stderr
