"""Series on the simulated rig (docs/series.md): a grid stored and read back, a tune that finds
the truth rig's optimum in a few runs, a trip then a resume, a restart then a resume, cancel,
and bad plans refused with nothing started. In this process, on the test's clock (the loop runs
as fast as it computes), with short runs on a hidden truth whose optimum is not the nominal
model's."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from clocks import ManualClock

from hardware.sim_rig import SimRig
from ppam_core.config import ConfigError, build_config
from ppam_core.params import plant_params
from ppam_core.simulate import simulate
from ppam_core.studies.sweep import sweep_config
from ppam_core.truth import PlantTruth, parse_truth
from server.control.errors import Refused
from server.control.rig_service import RigService
from server.runs.storage import RunStore
from server.series.progress import objective_of

TRUTH = parse_truth((Path(__file__).parent / "data" / "series_truth.toml").read_text())
FREQUENCY_HZ = 1.75
SHORT = build_config({"run": {"duration_s": 4.0}, "energy": {"start_s": 2.0},
                      "trajectory": {"kind": "sine", "frequency_hz": FREQUENCY_HZ}}).model_dump(mode="json")
QUICK_REST = {"rest_s": 0.6, "settle_deg": 180.0}  # a rest of one still-window: the runs are what is tested


def service(data: Path, truth: PlantTruth | None = TRUTH, emit=None) -> RigService:
    return RigService(SimRig(truth=truth), data, emit=emit, clock=ManualClock()).start()


def wait_series(svc: RigService, series_id: int, timeout_s: float = 120.0):
    return svc.wait_series(series_id, timeout_s), svc.writer.call("series_runs", series_id)


def grid_plan(values: list[float], repeat: int = 1) -> dict:
    return {"kind": "grid", "grid": {"controller.ps_nm": values}, "repeat": repeat, "config": SHORT, **QUICK_REST}


def test_a_grid_series_runs_the_product_of_its_grids_and_stores_every_run_tagged(tmp_path: Path) -> None:
    svc = service(tmp_path)
    try:
        plan = {"kind": "grid", "grid": {"trajectory.frequency_hz": [1.5, 2.0], "controller.ps_nm": [14.0, 30.0]},
                "repeat": 2, "config": SHORT, **QUICK_REST}
        sid = svc.start_series(plan)
        rec, runs = wait_series(svc, sid)
    finally:
        svc.shutdown()
    assert rec.status == "done" and rec.cause is None
    assert [r.index for r in runs] == list(range(8)) and all(r.counted for r in runs)
    assert [(r.values["trajectory.frequency_hz"], r.values["controller.ps_nm"]) for r in runs] == [
        (1.5, 14.0), (1.5, 14.0), (1.5, 30.0), (1.5, 30.0), (2.0, 14.0), (2.0, 14.0), (2.0, 30.0), (2.0, 30.0)]
    store = RunStore.in_dir(tmp_path, readonly=True)
    for r in runs:
        run = store.get_run(r.run_id)
        assert run.status == "done" and run.summary["series"]["id"] == sid and run.summary["series"]["index"] == r.index
        assert run.config["controller"]["ps_nm"] == r.values["controller.ps_nm"]
        assert run.config["controller"]["ps_mode"] == "constant"  # else the varied p_s would not apply
        assert r.objective == pytest.approx(objective_of(run.summary, "exergy_in_j"))
        assert store.sample_count(r.run_id) == 2000  # an ordinary stored run: every download reads it
    assert runs[0].objective == runs[1].objective  # the simulated rig repeats a run to the last digit
    per_point = rec.optimum["per_point"]
    assert [o["values"]["trajectory.frequency_hz"] for o in per_point] == [1.5, 2.0]


def truth_grid_optimum_nm(frequency_hz: float) -> float:
    """The truth rig's 1 Nm grid optimum over 6-52 Nm, offline (the simulated rig runs the same
    plant and controller tick for tick: tests/test_lockstep.py)."""
    base = build_config(SHORT)
    best = min(range(6, 53), key=lambda ps: (objective_of(simulate(
        sweep_config(base, frequency_hz, ps), plant=plant_params(TRUTH.plant_config(sweep_config(base, frequency_hz, ps)))
    ).summary(), "exergy_in_j"), ps))
    return float(best)


def test_a_tune_finds_the_truth_rigs_grid_optimum_within_1_nm_in_at_most_12_runs(tmp_path: Path) -> None:
    svc = service(tmp_path)
    try:
        sid = svc.start_series({"kind": "tune", "tune": {"controller.ps_nm": [6, 52]}, "config": SHORT, **QUICK_REST})
        rec, runs = wait_series(svc, sid)
    finally:
        svc.shutdown()
    grid_best = truth_grid_optimum_nm(FREQUENCY_HZ)
    assert rec.status == "done" and len(runs) <= 12
    opt = rec.optimum
    assert abs(opt["values"]["controller.ps_nm"] - grid_best) <= 1.0
    assert opt["n_runs"] == len(runs) and opt["uncertainty"]["controller.ps_nm"] <= 1.0
    nominal_calculated = min(range(6, 53), key=lambda ps: objective_of(simulate(
        sweep_config(build_config(SHORT), FREQUENCY_HZ, ps)).summary(), "exergy_in_j"))
    assert abs(grid_best - nominal_calculated) >= 3  # the truth's optimum is not the nominal model's


def test_a_trip_mid_series_stops_it_and_a_resume_after_reset_completes_it_without_repeating_or_losing_a_run(
        tmp_path: Path) -> None:
    started: list[int] = []
    holder: dict = {}

    def emit(msg: dict) -> None:
        if msg.get("kind") == "status" and msg.get("event") == "started":
            started.append(msg["run_id"])
            if len(started) == 3:  # the e-stop during the series' third run
                holder["svc"].estop("test")

    svc = holder["svc"] = service(tmp_path, emit=emit)
    try:
        sid = svc.start_series(grid_plan([10.0, 20.0, 30.0, 40.0, 50.0]))
        rec, runs = wait_series(svc, sid)
        assert rec.status == "stopped" and rec.cause["reason"] == "estop"
        assert [r.counted for r in runs] == [True, True, False]
        with pytest.raises(Refused, match="reset"):
            svc.resume_series(sid)  # still tripped: nothing starts
        svc.reset()
        svc.resume_series(sid)
        rec, runs = wait_series(svc, sid)
    finally:
        svc.shutdown()
    assert rec.status == "done" and rec.cause is None
    counted = [r for r in runs if r.counted]
    assert sorted(r.index for r in counted) == [0, 1, 2, 3, 4]  # each run of the plan once
    assert [r.values["controller.ps_nm"] for r in sorted(counted, key=lambda r: r.index)] == [10, 20, 30, 40, 50]
    aborted = [r for r in runs if not r.counted]
    assert len(aborted) == 1 and aborted[0].index == 2  # the tripped attempt is kept, and run again
    assert RunStore.in_dir(tmp_path, readonly=True).get_run(aborted[0].run_id).status == "aborted"


def test_a_restart_mid_series_leaves_it_stopped_and_a_new_service_resumes_it(tmp_path: Path) -> None:
    second_run = threading.Event()

    def emit(msg: dict) -> None:
        if msg.get("kind") == "status" and msg.get("event") == "started" and msg["run_id"] == 2:
            second_run.set()

    svc = service(tmp_path, emit=emit)
    sid = svc.start_series(grid_plan([10.0, 20.0, 30.0]))
    assert second_run.wait(60.0)
    svc.shutdown()  # `ppam serve` stopping mid-run (SIGTERM)
    svc = service(tmp_path)
    try:
        rec = svc.writer.call("get_series", sid)
        assert rec.status == "stopped" and rec.cause["reason"] in ("shutdown", "restart")
        svc.resume_series(sid)
        rec, runs = wait_series(svc, sid)
    finally:
        svc.shutdown()
    assert rec.status == "done"
    assert sorted(r.index for r in runs if r.counted) == [0, 1, 2]


def test_a_series_left_running_by_a_dead_process_is_stopped_at_the_next_start(tmp_path: Path) -> None:
    store = RunStore.in_dir(tmp_path)
    sid = store.create_series(grid_plan([10.0]))
    store.close()
    svc = service(tmp_path)
    try:
        rec = svc.writer.call("get_series", sid)
    finally:
        svc.shutdown()
    assert rec.status == "stopped" and rec.cause["reason"] == "restart"


def test_cancel_ends_the_run_stopped_with_its_data_and_the_series_cancelled_for_good(tmp_path: Path) -> None:
    holder: dict = {}

    def emit(msg: dict) -> None:
        if msg.get("kind") == "status" and msg.get("event") == "started":
            holder["svc"].end_series("cancelled")

    svc = holder["svc"] = service(tmp_path, emit=emit)
    try:
        sid = svc.start_series(grid_plan([10.0, 20.0]))
        rec, runs = wait_series(svc, sid)
        assert rec.status == "cancelled" and rec.cause["reason"] == "cancelled"
        assert len(runs) == 1 and not runs[0].counted
        with pytest.raises(Refused, match="cancelled"):
            svc.resume_series(sid)
        assert svc.state == "idle"  # not tripped: a cancel is no fault
    finally:
        svc.shutdown()


@pytest.mark.parametrize(("plan", "named"), [
    ({"kind": "grid", "grid": {"controller.ps_nm": [10.0, 99.0]}}, "controller.ps_nm = 99.0"),
    ({"kind": "grid", "grid": {"controller.nosuch": [1.0]}}, "unknown key 'controller.nosuch'"),
    ({"kind": "grid", "grid": {"trajectory.kind": [1.0]}}, "trajectory.kind is not a numeric"),
    ({"kind": "tune", "tune": {"controller.ps_nm": [30.0, 10.0]}}, "lo < hi"),
    ({"kind": "tune", "tune": {"controller.ps_nm": [6.0, 52.0]}, "objective": "speed"}, "objective"),
    ({"kind": "grid", "grid": {"controller.ps_nm": [10.0]}, "config": {"run": {"duration_s": -1}}}, "run.duration_s"),
])
def test_a_bad_plan_is_refused_naming_the_key_and_nothing_starts(tmp_path: Path, plan: dict, named: str) -> None:
    svc = service(tmp_path)
    try:
        with pytest.raises(ConfigError) as err:
            svc.start_series(plan)
        assert named in str(err.value)
        assert svc.writer.call("list_series") == [] and svc.writer.call("list_runs") == []
        assert svc.activity is None
    finally:
        svc.shutdown()
