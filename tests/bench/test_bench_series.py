"""A series on the simulated rig (docs/series.md): what it adds per run beyond the run's
duration and its rest (the loop's real clock), and how many runs the tune needs to reach the
1 Nm grid's optimum (±1 Nm) on a truth rig whose optimum is not the nominal model's, at the
thesis's three frequencies (on the test's clock: the count, not the time, is the figure)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))

from clocks import ManualClock  # noqa: E402
from test_series import SHORT, TRUTH, truth_grid_optimum_nm, wait_series  # noqa: E402

from hardware.sim_rig import SimRig  # noqa: E402
from server.control.rig_service import RigService  # noqa: E402
from server.runs.storage import RunStore  # noqa: E402

RUN_S = 2.0
RUNS = 5


def test_bench_series_overhead_per_run_beyond_duration_and_rest(tmp_path: Path, figure) -> None:
    svc = RigService(SimRig(truth=TRUTH), tmp_path).start()
    try:
        config = {**SHORT, "run": {"duration_s": RUN_S}, "energy": {"start_s": 1.0}}
        t0 = time.monotonic()
        sid = svc.start_series({"kind": "grid", "grid": {"controller.ps_nm": [12.0, 18.0, 24.0, 30.0, 36.0]},
                                "config": config, "rest_s": 0.6, "settle_deg": 180.0})
        rec, runs = wait_series(svc, sid, timeout_s=300.0)
        wall_s = time.monotonic() - t0
    finally:
        svc.shutdown()
    store = RunStore.in_dir(tmp_path, readonly=True)
    rest_s = sum(store.get_run(r.run_id).summary["series"]["rest"]["s"] for r in runs)
    assert rec.status == "done" and len(runs) == RUNS
    figure("series: wall time per run beyond its duration and rest", (wall_s - RUNS * RUN_S - rest_s) / RUNS, "s",
           at_most=1.5)


def test_bench_tune_runs_to_the_grid_optimum(tmp_path: Path, figure) -> None:
    for frequency_hz in (1.5, 1.75, 2.0):
        svc = RigService(SimRig(truth=TRUTH), tmp_path / f"{frequency_hz}", clock=ManualClock()).start()
        try:
            config = {**SHORT, "trajectory": {"kind": "sine", "frequency_hz": frequency_hz}}
            sid = svc.start_series({"kind": "tune", "tune": {"controller.ps_nm": [6, 52]}, "config": config,
                                    "rest_s": 0.6, "settle_deg": 180.0})
            rec, runs = wait_series(svc, sid, timeout_s=600.0)
        finally:
            svc.shutdown()
        grid = truth_grid_optimum_nm(frequency_hz)
        found = rec.optimum["values"]["controller.ps_nm"]
        figure(f"tune at {frequency_hz:g} Hz: runs (a 1 Nm grid over 6-52 Nm: 47)", len(runs), "runs", at_most=12)
        figure(f"tune at {frequency_hz:g} Hz: |optimum - grid optimum {grid:g} Nm|", abs(found - grid), "Nm",
               at_most=1.0)
