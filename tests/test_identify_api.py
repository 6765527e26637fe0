"""POST /api/identify and /api/identify/apply against the session's real `ppam serve`
(simulated rig, SQLite, one worker process for the replays): runs recorded through the API,
identified from the current configuration's model, the answer's structure and the estimate
against the model the simulated rig ran; each refusal naming its field, changing nothing; 409
during a run; "Use as model" writing the configuration, audited, refused without token or lease."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest
from serve_process import AUTH, TOKEN, Served, fresh_service, wait_status
from stored_runs import store_simulated_run

from server.web.auth import Principal
from server.web.lab_service import Invalid, LabService

M1 = "model.pendulum.m1_kg"


def _record(c: httpx.Client, duration_s: float) -> int:
    r = c.post("/api/runs", json={"run": {"duration_s": duration_s}, "energy": {"start_s": 0.5}})
    assert r.status_code == 201, r.text
    run = wait_status(c, r.json()["id"], ("done", "aborted", "failed"))
    assert run["status"] == "done", run
    return run["id"]


@pytest.fixture(scope="module")
def recorded(served: Served) -> dict[str, int]:
    """A 2 s tracking run (four 0.5 s windows) and a 1 s one (shorter than identification's 1.5 s)."""
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as c:
        fresh_service(c)
        return {"run": _record(c, 2.0), "short": _record(c, 1.0)}


def _audits(api: httpx.Client, action: str) -> list[dict]:
    return [e["detail"] for e in api.get("/api/events", params={"limit": 1000}).json()
            if e["kind"] == "audit" and e["detail"].get("action") == action]


def test_identify_recovers_the_mass_the_simulated_rig_ran_within_3_stderr(op, api, recorded) -> None:
    run_id = recorded["run"]
    # the simulated rig (no --truth) runs the run's own configured model: that is the truth here
    truth = api.get(f"/api/runs/{run_id}").json()["config"]["model"]["pendulum"]["m1_kg"]
    nominal = round(truth * 1.12, 3)  # the configured model is wrong by 12 %: the fit starts there
    assert op.patch("/api/config", json={"model": {"pendulum": {"m1_kg": nominal}}}).status_code == 200
    r = op.post("/api/identify", json={"runs": [run_id], "params": [M1]})
    assert r.status_code == 200, r.text
    doc = r.json()
    est = doc["parameters"][M1]
    print(f"identify m1 from a 2 s run: {est['value']:.4f} +- {est['stderr']:.4f} kg (rig {truth}, start {nominal}), "
          f"{doc['wall_s']:.2f} s wall, {doc['evaluations']} replays")
    assert doc["runs"] == [run_id] and doc["correlation"]["keys"] == [M1]
    assert set(est) >= {"value", "stderr", "initial", "bounds", "identifiable"}
    assert est["initial"] == nominal and est["bounds"] == [1.0, 12.0]  # the menu's default bounds
    assert est["identifiable"] and doc["unidentifiable"] == []
    assert abs(est["value"] - truth) <= 3.0 * est["stderr"], est
    assert abs(est["value"] - truth) <= 0.02 * truth, est  # and it is a real estimate: 12 % off became < 2 %
    rms = doc["residual_rms"]
    assert set(rms["before"]) == set(rms["after"]) == {"theta_deg", "p1_bar", "p2_bar"}
    assert rms["after"]["theta_deg"] < rms["before"]["theta_deg"]
    assert isinstance(doc["wall_s"], float) and doc["evaluations"] > 0  # the wall time is reported, not judged
    assert api.get("/api/health").json()["web_activity"] is None  # the rig is free again
    (audit,) = [a for a in _audits(api, "identify") if a["runs"] == [run_id]][-1:]
    assert audit["who"] == "api-token" and audit["params"] == [M1]


@pytest.mark.parametrize("body, status, named", [
    ({"params": ["model.pendulum.mass_kg"]}, 422, "params model.pendulum.mass_kg: unknown key"),
    ({"params": ["model.pendulum.l1_m"]}, 422, "params model.pendulum.l1_m: a configuration key, but not one"),
    ({"params": [M1], "bounds": {M1: [6.0, 8.0]}}, 422, f"bounds {M1}=6:8: exclude the nominal value 5.327"),
    ({"params": [M1], "bounds": {M1: [4.0, 25.0]}}, 422, f"bounds {M1}=4:25: outside the key's"),
    ({"params": [M1], "bounds": {"model.pendulum.friction_nms": [0.0, 1.0]}}, 422,
     "bounds model.pendulum.friction_nms: not among --params"),
    ({"params": [M1], "bounds": {M1: [4.0]}}, 422, f"bounds.{M1}: List should have at least 2 items"),
    ({"params": [], "runs": ["run"]}, 422, "params: List should have at least 1 item"),
    ({"params": [M1, M1]}, 422, "a key is repeated"),
    ({"params": [M1], "runs": []}, 422, "runs: List should have at least 1 item"),
    ({"params": [M1], "runs": list(range(21))}, 422, "runs: List should have at most 20 items"),
    ({"params": [M1], "runs": ["short"]}, 422, "runs: run {short}: 1.00 s is too short"),
    ({"params": [M1], "runs": ["run", "run"]}, 422, "runs: run {run} is repeated"),
    ({"params": [M1], "runs": [987654]}, 404, "no run 987654"),
    ({"params": [M1], "extra": 1}, 422, "unknown key 'extra'"),
])
def test_identify_refuses_bad_input_by_field_and_changes_nothing(op, api, recorded, body, status, named) -> None:
    runs = [recorded.get(r, r) if isinstance(r, str) else r for r in body.get("runs", ["run"])]
    body = {**body, "runs": runs}
    before = api.get("/api/events", params={"limit": 1000}).json()
    r = op.post("/api/identify", json=body)
    assert r.status_code == status, r.text
    assert named.format(**recorded) in " | ".join(r.json()["detail"] if isinstance(r.json()["detail"], list)
                                                  else [r.json()["detail"]]), r.text
    assert api.get("/api/health").json()["web_activity"] is None
    assert not [e for e in api.get("/api/events", params={"limit": 1000}).json()
                if e not in before and e["detail"].get("action") == "identify"]


def test_identify_is_refused_with_409_while_a_run_is_active(op, api, recorded) -> None:
    r = op.post("/api/runs", json={"run": {"duration_s": 30.0}})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    try:
        assert wait_status(api, run_id, ("running",))["status"] == "running"
        refused = op.post("/api/identify", json={"runs": [recorded["run"]], "params": [M1]})
        assert refused.status_code == 409, refused.text
        assert "a run or series is active" in refused.json()["detail"]
    finally:
        op.post(f"/api/runs/{run_id}/stop")
    assert wait_status(api, run_id, ("done", "aborted", "failed"))["status"] == "done"


def test_use_as_model_writes_the_configuration_and_audits_who_and_the_values(op, api) -> None:
    values = {M1: 5.41, "model.pneumatics.valve_c_scale[2]": 0.8, "model.pneumatics.leak_c": 0.2}
    r = op.post("/api/identify/apply", json={"values": values})
    assert r.status_code == 200, r.text
    cfg = api.get("/api/config").json()
    assert cfg["model"]["pendulum"]["m1_kg"] == 5.41
    assert cfg["model"]["pneumatics"]["valve_c_scale"] == [1, 1, 0.8, 1, 1, 1, 1, 1]
    assert cfg["model"]["pneumatics"]["leak_c"] == [0.2, 0.2]  # the bare key: both muscles
    audit = _audits(api, "use_identified_model")[-1]
    assert audit["who"] == "api-token" and audit["values"] == values
    assert audit["changed"][M1] == [5.327, 5.41]


@pytest.mark.parametrize("values, named", [
    ({M1: 100.0}, "model.pendulum.m1_kg = 100"),
    ({M1: 5.5, "model.pneumatics.valve_c_scale[2]": -1.0}, "valve_c_scale"),
    ({"model.pendulum.l1_m": 0.5}, "values model.pendulum.l1_m: a configuration key, but not one"),
    ({}, "values: give at least one"),
])
def test_use_as_model_refuses_a_bad_value_by_name_and_changes_nothing(op, api, values, named) -> None:
    before = api.get("/api/config").json()
    r = op.post("/api/identify/apply", json={"values": values})
    assert r.status_code == 422, r.text
    assert named in " | ".join(r.json()["detail"]), r.text
    assert api.get("/api/config").json() == before


def test_use_as_model_is_refused_without_the_token_or_the_lease(served: Served, op, api) -> None:
    before = api.get("/api/config").json()
    body = {"values": {M1: 5.6}}
    assert api.post("/api/identify/apply", json=body).status_code == 401
    with httpx.Client(base_url=served.url, timeout=30.0) as browser:
        assert browser.post("/login", data={"token": TOKEN, "name": "Ada"}).status_code in (200, 303)
        assert browser.post("/api/lease", json={"force": True}).status_code == 200
        refused = op.post("/api/identify/apply", json=body)
        assert refused.status_code == 409 and "observer" in refused.text
        assert op.post("/api/identify", json={"runs": [1], "params": [M1]}).status_code == 409
        browser.delete("/api/lease")
    assert api.get("/api/config").json() == before


def test_the_e_stop_and_reads_answer_while_an_identification_runs(served: Served, op, api, recorded) -> None:
    """The replays run in a worker process and the request in the threadpool: the event loop, and
    with it the e-stop, is free meanwhile (measured, not asserted: the time the e-stop took)."""
    body = {"runs": [recorded["run"]], "params": [M1, "model.pneumatics.polytropic_n"]}
    with ThreadPoolExecutor(1) as pool, httpx.Client(base_url=served.url, headers=AUTH, timeout=120.0) as c:
        pending = pool.submit(c.post, "/api/identify", json=body)
        while api.get("/api/health").json()["web_activity"] is None and not pending.done():
            time.sleep(0.02)
        activity = api.get("/api/health").json()["web_activity"]
        t0 = time.monotonic()
        stopped = op.post("/api/estop")
        print(f"e-stop answered in {(time.monotonic() - t0) * 1e3:.0f} ms during an identification")
        assert activity is not None and activity["what"] == "model identification", "it ended before it was seen"
        assert stopped.status_code == 200 and api.get("/api/runs").status_code == 200
        assert pending.result().status_code == 200, pending.result().text
    assert op.post("/api/reset").status_code == 200


def test_identify_refuses_more_than_60_s_of_records_from_the_web(tmp_path) -> None:
    """Checked before anything runs (no controller is needed to refuse it)."""
    run_id = store_simulated_run(tmp_path, 61.0, 0.002)
    lab = LabService(tmp_path, None, "sim")  # type: ignore[arg-type]
    with pytest.raises(Invalid, match=r"runs: 61 s of records in all; at most 60 s"):
        lab.identify([run_id], [M1], {}, Principal("bearer", "api-token", "api-token"))
    assert lab.activity is None
