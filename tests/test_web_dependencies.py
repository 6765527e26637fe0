"""The web app's routes take the lab service and the caller as FastAPI dependencies
(server/web/deps.py): tests can replace either with `app.dependency_overrides`. These tests
run the app in-process with FastAPI's TestClient against a real rig service (the simulated
rig's real-time loop, SQLite in a temporary data directory) and no web process."""

from __future__ import annotations

import csv
import io
import time

import pytest
from fastapi.testclient import TestClient

from hardware.factory import make_rig
from server.control.errors import Refused
from server.control.rig_service import RigService
from server.web.app import create_app
from server.web.auth import Authenticator, OperatorToken, Principal, require_principal
from server.web.deps import lab_service
from server.web.lab_service import LabService

TOKEN = "dependency-test-token-0123456789"
ADA = Principal("session", "session-ada", "Ada")


@pytest.fixture(scope="module")
def rig_service(tmp_path_factory: pytest.TempPathFactory):
    svc = RigService(make_rig("sim", None, seed=0), tmp_path_factory.mktemp("deps") / "data").start()
    yield svc
    svc.shutdown()


@pytest.fixture()
def app_client(rig_service: RigService):
    lab = LabService(rig_service.data_dir, rig_service, "sim", refused=(Refused,))
    app = create_app(lab, Authenticator(OperatorToken(TOKEN, "env")))
    with TestClient(app, base_url="http://127.0.0.1") as client:
        yield app, client


def test_an_overridden_caller_is_the_operator_and_the_one_audited(app_client) -> None:
    app, client = app_client
    before = client.get("/api/config").json()["run"]["duration_s"]
    assert client.patch("/api/config", json={"run": {"duration_s": before + 1}}).status_code == 401
    app.dependency_overrides[require_principal] = lambda: ADA
    try:
        r = client.patch("/api/config", json={"run": {"duration_s": before + 1}})
        assert r.status_code == 200, r.text
    finally:
        app.dependency_overrides.clear()
    assert client.get("/api/config").json()["run"]["duration_s"] == before + 1
    audits = [e["detail"] for e in client.get("/api/events").json() if e["kind"] == "audit"]
    assert audits[-1]["action"] == "config_patch" and audits[-1]["who"] == "Ada"
    # the override is gone: the same request is refused again, before its body is read
    assert client.patch("/api/config", json={"run": {"duration_s": 1.0}}).status_code == 401


def test_an_overridden_service_is_the_one_every_route_reads(app_client, rig_service: RigService, tmp_path) -> None:
    app, client = app_client
    (tmp_path / "config.toml").write_text("[run]\nduration_s = 7.5\n\n[energy]\nstart_s = 1.0\n")
    other = LabService(tmp_path, rig_service, "sim", refused=(Refused,))
    app.dependency_overrides[lab_service] = lambda: other
    try:
        assert client.get("/api/config").json()["run"]["duration_s"] == 7.5
        assert client.get("/api/runs").json() == []  # the other directory has no database yet
    finally:
        app.dependency_overrides.clear()
    assert client.get("/api/config").json()["run"]["duration_s"] != 7.5


def test_a_run_through_the_app_stores_every_tick_and_downloads_them(app_client) -> None:
    app, client = app_client
    auth = {"Authorization": f"Bearer {TOKEN}"}
    r = client.post("/api/runs", json={"run": {"duration_s": 0.5}, "energy": {"start_s": 0.0}}, headers=auth)
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    for _ in range(600):
        run = client.get(f"/api/runs/{run_id}").json()
        if run["status"] not in ("queued", "running"):
            break
        time.sleep(0.05)
    assert run["status"] == "done", run
    ticks = round(0.5 / run["config"]["controller"]["sample_time_s"])
    assert run["samples"] == ticks
    rows = list(csv.reader(io.StringIO(client.get(f"/api/runs/{run_id}/data.csv").text)))
    assert len(rows) == 1 + ticks  # the header and every tick
