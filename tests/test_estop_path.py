"""The rig goes safe whatever happens to the web process (docs/reliability.md, "the web process"):
the e-stop reaches the rig process through its own listener, so it works with the web process
frozen (SIGSTOP), from a script and from the dashboard's button; a frozen web process ends a
running run `aborted` with `web_lost` (the deadman, at its default 0.25 s); SIGTERM vents at
once, before uvicorn drains a connection. Each service here is its own: these tests freeze and
stop it. Timing figures are the bench's (tests/bench/test_bench_estop.py), not asserted here.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from browser_session import log_in
from serve_process import AUTH, TOKEN, Served, slow_upload, start_serve, stop_serve

LONG_RUN = {"run": {"duration_s": 30.0}}


def web_pid(served: Served) -> int:
    return served.proc.pid  # `ppam serve` is the web process (the rig process is its child)


def listener_state(served: Served, timeout_s: float = 2.0) -> dict:
    return httpx.get(served.estop_url.replace("/estop", "/state"), timeout=timeout_s).json()


def wait_state(served: Served, predicate, timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        st = listener_state(served)
        if predicate(st) or time.monotonic() > deadline:
            return st
        time.sleep(0.02)


@contextmanager
def frozen(pid: int):
    os.kill(pid, signal.SIGSTOP)
    try:
        yield
    finally:
        os.kill(pid, signal.SIGCONT)


def health_until(c: httpx.Client, predicate, timeout_s: float = 5.0) -> dict:
    """The web process's health once it shows what the rig did: it is the rig's state as last heard,
    at most one refresh old (server/web/health_cache.py), not a round trip."""
    deadline = time.monotonic() + timeout_s
    while True:
        controller = c.get("/api/health").json()["controller"]
        if predicate(controller) or time.monotonic() > deadline:
            return controller
        time.sleep(0.05)


def stored_run(data: Path, run_id: int) -> tuple[str, list[str]]:
    """The run's status and event kinds, read from runs.sqlite directly (the web process may be frozen)."""
    with sqlite3.connect(f"file:{data / 'runs.sqlite'}?mode=ro", uri=True, timeout=10.0) as db:
        status = db.execute("SELECT status FROM runs WHERE id = ?", (run_id,)).fetchone()[0]
        kinds = [k for (k,) in db.execute("SELECT kind FROM events WHERE run_id = ? ORDER BY id", (run_id,))]
    return status, kinds


def start_long_run(c: httpx.Client) -> int:
    assert c.post("/api/lease", json={"force": True}).status_code == 200
    r = c.post("/api/runs", json=LONG_RUN)
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    deadline = time.monotonic() + 30
    while c.get(f"/api/runs/{run_id}").json()["status"] != "running":
        assert time.monotonic() < deadline, "the run did not start"
        time.sleep(0.05)
    return run_id


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Served:
    """At the default deadman (0.25 s): what a lab runs."""
    s = start_serve(tmp_path_factory.mktemp("estop") / "data", deadman_s=None)
    yield s
    stop_serve(s)


@pytest.fixture(autouse=True)
def idle_rig(service: Served) -> None:
    """Each test starts on an idle rig, whatever the one before it left."""
    with httpx.Client(base_url=service.url, headers=AUTH, timeout=30.0) as c:
        if c.get("/api/health").json()["controller"]["state"] == "tripped":
            assert c.post("/api/lease", json={"force": True}).status_code == 200
            assert c.post("/api/reset").status_code == 200


def test_health_names_the_estop_url_and_the_banner_prints_it(service: Served) -> None:
    health = httpx.get(service.url + "/api/health").json()
    assert health["estop_url"] == service.estop_url  # the banner's (serve_process.BANNER)
    assert health["controller"]["deadman_s"] == 0.25
    assert TOKEN not in service.log()  # from PPAM_TOKEN: never printed


def test_the_estop_listener_refuses_what_the_api_refuses(service: Served) -> None:
    url = service.estop_url
    assert httpx.post(url).status_code == 401
    assert httpx.post(url, headers={"Authorization": "Bearer " + TOKEN[::-1]}).status_code == 401
    assert httpx.post(url, headers={**AUTH, "Origin": "http://127.0.0.1:9999"}).status_code == 403
    assert httpx.post(url, headers={**AUTH, "Host": "evil.example:" + url.split(":")[2].split("/")[0]}).status_code == 421
    assert httpx.post(url, headers=AUTH, content=b"x" * 10_000).status_code == 413
    assert listener_state(service)["state"] == "idle"  # none of them stopped anything


def test_the_estop_url_stops_a_run_while_the_web_process_is_frozen(service: Served) -> None:
    with httpx.Client(base_url=service.url, headers=AUTH, timeout=30.0) as c:
        run_id = start_long_run(c)
        with frozen(web_pid(service)):
            r = httpx.post(service.estop_url, headers=AUTH, timeout=5.0)
            assert r.status_code == 200 and r.json()["state"] == "tripped"
            assert r.json()["trip"]["reason"] == "estop" and r.json()["trip"]["detail"]["source"] == "api-token"
            st = listener_state(service)
            assert st["state"] == "tripped"
            # health, still frozen, would not answer; the rig's own answer is the listener's
        status, kinds = wait_for_end(service.data_dir, run_id)
        assert status == "aborted" and "estop" in kinds
        assert (health_until(c, lambda h: h["trip"] is not None)["trip"] or {}).get("reason") == "estop"
        assert c.post("/api/reset").status_code == 200


def test_a_frozen_web_process_ends_the_run_web_lost_and_latches(service: Served) -> None:
    with httpx.Client(base_url=service.url, headers=AUTH, timeout=30.0) as c:
        run_id = start_long_run(c)
        with frozen(web_pid(service)):
            st = wait_state(service, lambda s: s["state"] == "tripped", timeout_s=10.0)
            assert st["state"] == "tripped" and st["trip"]["reason"] == "web_lost", st
            assert "stalled_s" in st["trip"]["detail"]  # its rule is pinned on the test's clock (test_web_bounds.py)
            status, kinds = wait_for_end(service.data_dir, run_id)
            assert status == "aborted" and "web_lost" in kinds
        latch = json.loads((service.data_dir / "latch.json").read_text())
        assert latch["reason"] == "web_lost"  # a restart comes up tripped too
        run = c.get(f"/api/runs/{run_id}").json()
        assert run["ended_by"] == run["stop"]["reason"] == "web_lost"
        assert health_until(c, lambda h: h["state"] == "tripped")["state"] == "tripped"
        assert c.post("/api/reset").status_code == 200


def test_an_idle_rig_does_not_trip_when_the_web_process_freezes(service: Served) -> None:
    with frozen(web_pid(service)):
        time.sleep(0.6)  # over twice the deadman's 0.25 s
        assert listener_state(service)["state"] == "idle"
    assert httpx.get(service.url + "/api/health").json()["controller"]["state"] == "idle"


def test_the_dashboard_button_stops_the_rig_through_the_listener(service: Served, browser) -> None:
    page = log_in(browser, service.url, "Grace", {"width": 1366, "height": 768})
    try:
        button = page.get_by_role("button", name="EMERGENCY STOP")
        box = button.bounding_box()
        assert box is not None and box["y"] >= 0 and box["y"] + box["height"] <= 768  # on screen, fixed
        page.mouse.wheel(0, 3000)  # the panel scrolls; the button does not
        assert button.bounding_box() == box
        with frozen(web_pid(service)):  # only the listener can answer now
            button.click()
            st = wait_state(service, lambda s: s["state"] == "tripped", timeout_s=10.0)
            page.get_by_role("status").filter(has_text="rig stopped").wait_for(timeout=10_000)
        assert st["trip"]["reason"] == "estop" and st["trip"]["detail"]["source"] == "Grace"
        with httpx.Client(base_url=service.url, headers=AUTH, timeout=30.0) as c:
            assert c.post("/api/lease", json={"force": True}).status_code == 200
            assert c.post("/api/reset").status_code == 200
    finally:
        page.context.close()


def test_a_logged_out_session_cannot_use_the_listener(service: Served) -> None:
    with httpx.Client(base_url=service.url, timeout=30.0) as c:
        sid = c.post("/login", data={"token": TOKEN, "name": "Ada"}, follow_redirects=False).cookies[service.cookie]
        cookie = {"Cookie": f"{service.cookie}={sid}", "Origin": service.url}
        c.post("/logout", headers={"Origin": service.url})
    deadline = time.monotonic() + 5
    while httpx.post(service.estop_url, headers=cookie).status_code != 401:  # the revocation travels by pipe
        assert time.monotonic() < deadline, "a revoked session still stops the rig"
        time.sleep(0.05)
    assert listener_state(service)["state"] in ("idle", "tripped")


def test_health_answers_from_the_last_state_while_the_rig_process_is_frozen(service: Served) -> None:
    rig_pid = httpx.get(service.url + "/api/health").json()["controller_pid"]
    with frozen(rig_pid):
        time.sleep(2.5)  # past HEALTH_STALE_S
        r = httpx.get(service.url + "/api/health", timeout=2.0)  # no round trip: it cannot wait on the rig
        assert r.status_code == 200
        health = r.json()
        assert health["status"] == "degraded" and health["controller"]["health_age_s"] >= 2.0
        assert health["controller"]["pid"] == rig_pid  # the last state heard, with its age
    deadline = time.monotonic() + 10
    while httpx.get(service.url + "/api/health").json()["status"] != "ok":
        assert time.monotonic() < deadline
        time.sleep(0.1)


def test_sigterm_vents_and_aborts_the_run_before_connections_drain(tmp_path: Path) -> None:
    served = start_serve(tmp_path / "data")
    try:
        with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as c:
            run_id = start_long_run(c)
        with slow_upload(served):
            served.proc.send_signal(signal.SIGTERM)
            # uvicorn now waits up to its graceful 5 s for that upload: the rig must be safe already
            st = wait_state(served, lambda s: s["state"] == "tripped", timeout_s=3.0)
            assert served.proc.poll() is None  # still draining
        assert st["state"] == "tripped" and st["trip"]["reason"] == "shutdown", st
        assert served.proc.wait(30) == 0
        status, kinds = stored_run(served.data_dir, run_id)
        assert status == "aborted" and "shutdown" in kinds
        assert not (served.data_dir / "latch.json").exists() or json.loads(
            (served.data_dir / "latch.json").read_text()).get("reason") != "shutdown"  # no fault: not latched
    finally:
        stop_serve(served)


def wait_for_end(data: Path, run_id: int, timeout_s: float = 20.0) -> tuple[str, list[str]]:
    deadline = time.monotonic() + timeout_s
    while True:
        status, kinds = stored_run(data, run_id)
        if status not in ("queued", "running") or time.monotonic() > deadline:
            return status, kinds
        time.sleep(0.05)


def test_a_generated_token_is_printed_once_then_only_its_file(tmp_path: Path) -> None:
    data = tmp_path / "data"
    for start in ("first", "second"):
        served = start_serve(data, token=None)
        stop_serve(served)
        token = (data / "token").read_text().strip()
        if start == "first":
            assert f"Operator token: {token} (generated into {data / 'token'})" in served.log()
        else:
            assert token not in served.log() and f"Operator token: in {data / 'token'}" in served.log()


def test_the_estop_listener_comes_back_with_a_restarted_rig_process_and_knows_the_sessions(service: Served) -> None:
    with httpx.Client(base_url=service.url, timeout=30.0) as c:
        sid = c.post("/login", data={"token": TOKEN, "name": "Ada"}, follow_redirects=False).cookies[service.cookie]
    old = httpx.get(service.url + "/api/health").json()["controller_pid"]
    os.kill(old, signal.SIGKILL)
    deadline = time.monotonic() + 60
    while True:  # the supervisor starts a new rig process on the same listener port
        health = httpx.get(service.url + "/api/health").json()
        if health["controller_pid"] not in (None, old) and health["status"] == "ok":
            break
        assert time.monotonic() < deadline, health
        time.sleep(0.1)
    cookie = {"Cookie": f"{service.cookie}={sid}", "Origin": service.url}
    while (r := httpx.post(service.estop_url, headers=cookie)).status_code != 200:  # the sessions, pushed again
        assert time.monotonic() < deadline, r.text
        time.sleep(0.1)
    assert r.json()["trip"]["detail"]["source"] == "Ada"
    with httpx.Client(base_url=service.url, headers=AUTH, timeout=30.0) as c:
        c.post("/api/lease", json={"force": True})
        assert c.post("/api/reset").status_code == 200
