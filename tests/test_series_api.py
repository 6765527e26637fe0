"""/api/series against a real `ppam serve` on the simulated rig: bad plans refused with nothing
started, a grid series followed to its result, other activities refused while it runs, cancel,
and a restart of the service mid-series, then resume (docs/series.md)."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from serve_process import AUTH, TOKEN, Served, start_serve, stop_serve

SHORT = {"run": {"duration_s": 1.5}, "energy": {"start_s": 0.5}, "trajectory": {"kind": "sine", "frequency_hz": 1.75}}
QUICK_REST = {"rest_s": 0.6, "settle_deg": 180.0}


def grid(values: list[float], **extra) -> dict:
    return {"kind": "grid", "grid": {"controller.ps_nm": values}, "config": SHORT, **QUICK_REST, **extra}


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Served:
    s = start_serve(tmp_path_factory.mktemp("series") / "data")
    yield s
    stop_serve(s)


@contextmanager
def client(served: Served) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=served.url, headers={**AUTH, "Origin": served.url}, timeout=60.0) as c:
        assert c.post("/api/lease", json={"force": True}).status_code == 200
        yield c


def wait_status(c: httpx.Client, series_id: int, done: tuple[str, ...] = ("done", "stopped", "cancelled", "failed"),
                timeout_s: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        doc = c.get(f"/api/series/{series_id}").json()
        if doc["status"] in done:
            return doc
        assert time.monotonic() < deadline, doc
        time.sleep(0.1)


@pytest.mark.parametrize(("body", "named"), [
    (grid([10.0, 99.0]), "controller.ps_nm = 99.0"),
    ({"kind": "grid", "grid": {"controller.nosuch": [1.0]}}, "controller.nosuch"),
    ({"kind": "grid", "grid": {"controller.ps_nm": ["x"]}}, "grid.controller.ps_nm"),
    ({"kind": "tune", "tune": {"controller.ps_nm": [6.0]}}, "tune.controller.ps_nm"),
    (grid([10.0], config={"trajectory": {"frequency_hz": 50}}), "trajectory.frequency_hz"),
    ({"kind": "sweep"}, "kind"),
])
def test_a_bad_series_is_422_naming_the_key_and_nothing_starts(service: Served, body: dict, named: str) -> None:
    with client(service) as c:
        r = c.post("/api/series", json=body)
        assert r.status_code == 422, r.text
        assert named in r.text
        assert c.get("/api/series").json() == []
        assert c.get("/api/health").json()["controller"]["state"] == "idle"


def test_a_grid_series_runs_to_its_result_and_refuses_other_activities_meanwhile(service: Served) -> None:
    with client(service) as c:
        r = c.post("/api/series", json=grid([14.0, 26.0]))
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        assert r.json()["progress"] == {"done": 0, "planned": 2, "at_most": False}
        assert c.post("/api/runs", json={}).status_code == 409  # the series holds the rig
        assert c.post("/api/series", json=grid([20.0])).status_code == 409
        doc = wait_status(c, sid)
        assert doc["status"] == "done" and doc["n_runs"] == 2
        assert [r["values"]["controller.ps_nm"] for r in doc["runs"]] == [14.0, 26.0]
        assert doc["optimum"]["values"]["controller.ps_nm"] in (14.0, 26.0)
        run = c.get(f"/api/runs/{doc['runs'][0]['run_id']}").json()
        assert run["status"] == "done" and run["summary"]["series"]["id"] == sid
        listed = {r["id"]: r for r in c.get("/api/runs").json()}
        assert [listed[r["run_id"]]["series"]["index"] for r in doc["runs"]] == [0, 1]  # the run pickers mark them
        assert c.get(f"/api/runs/{doc['runs'][0]['run_id']}/data.csv").status_code == 200
        result = c.get(f"/api/series/{sid}/result.json").json()
        curve = result["curves"][0]
        assert [row["x"] for row in curve["rows"]] == [14.0, 26.0]
        assert len(curve["offline"]["nominal"]) >= 2 and curve["ps_calculated_nm"] > 0
        csv = c.get(f"/api/series/{sid}/result.csv")
        assert csv.status_code == 200 and csv.text.startswith("controller.ps_nm,exergy_in_j mean (J/period)")
        png = c.get(f"/api/series/{sid}/result.png")
        assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
        assert [s["series_id"] for s in c.get("/api/series").json()][0] == sid


def test_cancel_ends_the_series_for_good_and_the_rig_is_free(service: Served) -> None:
    with client(service) as c:
        sid = c.post("/api/series", json=grid([10.0, 20.0, 30.0], config={**SHORT, "run": {"duration_s": 4.0}})).json()["id"]
        deadline = time.monotonic() + 60
        while c.get("/api/health").json()["controller"]["run_id"] is None:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert c.post(f"/api/series/{sid}/cancel").status_code == 200
        doc = wait_status(c, sid)
        assert doc["status"] == "cancelled" and not doc["resumable"]
        assert c.post(f"/api/series/{sid}/resume").status_code == 409
        assert c.post(f"/api/series/{sid}/cancel").status_code == 409
        assert c.post("/api/series/999999/resume").status_code == 404


def test_a_restart_of_the_service_mid_series_then_resume_completes_it(tmp_path: Path) -> None:
    data = tmp_path / "data"
    served = start_serve(data)
    try:
        with client(served) as c:
            sid = c.post("/api/series", json=grid([10.0, 20.0, 30.0])).json()["id"]
            deadline = time.monotonic() + 60
            while c.get(f"/api/series/{sid}").json()["n_runs"] < 1:
                assert time.monotonic() < deadline
                time.sleep(0.05)
    finally:
        stop_serve(served)  # SIGTERM mid-series
    served = start_serve(data)
    try:
        with client(served) as c:
            doc = c.get(f"/api/series/{sid}").json()
            assert doc["status"] == "stopped" and doc["resumable"], doc
            assert c.post(f"/api/series/{sid}/resume").status_code == 200
            doc = wait_status(c, sid)
            assert doc["status"] == "done"
            counted = sorted(r["index"] for r in doc["runs"] if r["counted"])
            assert counted == [0, 1, 2]
    finally:
        stop_serve(served)


def test_the_python_clients_examples_in_docs_series_md_run_against_the_service(service: Served, capsys) -> None:
    """docs/series.md's ```python blocks, in order, in one namespace: what a student copies works."""
    text = (Path(__file__).parents[1] / "docs" / "series.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 3
    namespace: dict = {"URL": service.url, "TOKEN": TOKEN}
    for block in blocks:
        exec(compile(block, "docs/series.md", "exec"), namespace)  # noqa: S102 - our own documentation
    out = capsys.readouterr().out
    assert "done" in out and "422" in out and "controller.ps_nm = 99.0" in out
    assert namespace["run"].status == "done" and len(namespace["data"]) == 750
    assert namespace["series"].status == "done" and namespace["series"].progress["done"] == 2
    assert namespace["lab"].health()["controller"]["state"] == "idle"  # estop, then reset
