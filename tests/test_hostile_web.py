"""Adversarial use of the web process against a real
`ppam serve` on loopback: telemetry needs credentials and is capped, a viewer that stops reading
is dropped once, the e-stop answers and trips the rig during a flood of hostile connection
attempts, foreign Host names are refused (DNS rebinding), downloads are streamed and equal the
stored samples, failed logins are rate-limited and audited, logout releases the lease, /docs is
served from the package, and request bodies take no bool or float for an int.

Timings are printed (FIGURE lines), never asserted; docs/reliability.md has the figures."""

from __future__ import annotations

import asyncio
import csv
import io
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import websockets
from mat_reader import load_mat
from serve_process import AUTH, TOKEN, Served, start_serve, stop_serve, wait_status
from stored_runs import store_simulated_run

from ppam_core.records import COLUMNS
from server.runs.export import GAIN_COLUMNS, csv_header
from server.runs.storage import RunStore

MAX_VIEWERS = 3
ALLOWED_NAME = "rig1.lab.example"
STORED_S, STORED_PERIOD_S = 10.0, 0.001  # 10000 ticks: more than one streamed batch
FLOOD_IN_FLIGHT, FLOOD_S = 2000, 3.0
HOSTILE = Path(__file__).with_name("hostile_clients.py")


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    data = tmp_path_factory.mktemp("hostile") / "data"
    data.mkdir()
    return data, store_simulated_run(data, STORED_S, STORED_PERIOD_S)


@pytest.fixture(scope="module")
def served(stored: tuple[Path, int]) -> Served:
    s = start_serve(stored[0], env_extra={"PPAM_MAX_VIEWERS": str(MAX_VIEWERS), "PPAM_ALLOWED_HOSTS": ALLOWED_NAME})
    yield s
    stop_serve(s)


def _ws(served: Served, path: str = "/ws/telemetry") -> str:
    return served.url.replace("http://", "ws://") + path


def _session(served: Served) -> str:
    with httpx.Client(base_url=served.url) as c:
        return c.post("/login", data={"token": TOKEN, "name": "Mallory"}, follow_redirects=False).cookies[served.cookie]


def _web_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for {pid}")


def _viewers_gone(served: Served, timeout_s: float = 10.0) -> dict:
    """Health's telemetry block once the previous test's viewers have been unsubscribed."""
    deadline = time.monotonic() + timeout_s
    while True:
        tel = httpx.get(served.url + "/api/health").json()["telemetry"]
        if tel["websocket_viewers"] == 0 or time.monotonic() > deadline:
            return tel
        time.sleep(0.1)


# -- item 3: telemetry -------------------------------------------------------------------------------------------
async def _first_message(url: str, headers: dict, **connect: object) -> dict | int:
    """The first telemetry message, or the HTTP status of a refused handshake."""
    try:
        async with websockets.connect(url, additional_headers=headers, open_timeout=10, **connect) as ws:
            return json.loads(await asyncio.wait_for(ws.recv(), 10))
    except websockets.InvalidStatus as exc:
        return exc.response.status_code


def test_telemetry_needs_the_session_or_token_and_this_origin(served: Served) -> None:
    url, sid = _ws(served), _session(served)
    for refused in ({}, {"Authorization": "Bearer " + TOKEN[::-1]}, {"Cookie": f"{served.cookie}=forged"},
                    {"Cookie": f"{served.cookie}={sid}", "Origin": "http://evil.example"}):
        assert asyncio.run(_first_message(url, refused)) == 403, refused
    for allowed in (AUTH, {"Cookie": f"{served.cookie}={sid}", "Origin": served.url}):
        msg = asyncio.run(_first_message(url, allowed))
        assert isinstance(msg, dict) and msg["kind"] in ("telemetry", "status"), allowed


def test_telemetry_viewers_beyond_ppam_max_viewers_are_refused_with_a_close_code(served: Served) -> None:
    _viewers_gone(served)

    async def scenario() -> tuple[int | None, str]:
        viewers = [await websockets.connect(_ws(served), additional_headers=AUTH) for _ in range(MAX_VIEWERS)]
        try:
            for v in viewers:
                await asyncio.wait_for(v.recv(), 10)  # each is really streaming
            extra = await websockets.connect(_ws(served), additional_headers=AUTH)
            with pytest.raises(websockets.ConnectionClosed):
                while True:
                    await asyncio.wait_for(extra.recv(), 10)
            return extra.close_code, extra.close_reason
        finally:
            for v in viewers:
                await v.close()

    code, reason = asyncio.run(scenario())
    assert code == 1013 and "too many telemetry viewers" in reason and str(MAX_VIEWERS) in reason
    tel = _viewers_gone(served)
    assert tel["max_viewers"] == MAX_VIEWERS and tel["viewers_refused"] >= 1 and tel["websocket_viewers"] == 0


def test_a_viewer_that_stops_reading_is_dropped_once_counted_and_logged_once(served: Served) -> None:
    """A raw websocket client that never reads after the handshake. Its tiny receive buffer and
    segment size keep the kernel's buffers small (on loopback, 64 KB segments let the server's
    send buffer grow to megabytes), so the server's own queue fills within seconds."""
    _viewers_gone(served)
    host, port = served.url.removeprefix("http://").split(":")
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_MAXSEG, 536)
    sock.connect((host, int(port)))
    sock.sendall((f"GET /ws/telemetry HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                  "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                  f"Sec-WebSocket-Version: 13\r\nAuthorization: Bearer {TOKEN}\r\n\r\n").encode())
    assert sock.recv(12) == b"HTTP/1.1 101"
    t0 = time.monotonic()
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as op:
        op.post("/api/lease", json={"force": True})
        op.post("/api/reset")
        run_id = op.post("/api/runs", json={"run": {"duration_s": 60.0}}).json()["id"]  # run telemetry: larger
        try:
            while True:
                tel = op.get("/api/health").json()["telemetry"]
                if tel["viewers_dropped"] >= 1 or time.monotonic() - t0 > 60:
                    break
                time.sleep(0.25)
        finally:
            sock.close()
            op.post(f"/api/runs/{run_id}/stop")
            wait_status(op, run_id, ("done", "aborted", "failed"))
    print(f"FIGURE slow viewer dropped after {time.monotonic() - t0:.1f} s of not reading")
    assert tel["viewers_dropped"] == 1 and tel["websocket_viewers"] == 0
    log = served.log()
    assert log.count("telemetry viewer") == 1 and "dropped" in log
    assert "socket.send() raised exception" not in log


def test_estop_answers_and_trips_the_rig_while_2000_hostile_attempts_are_in_flight(served: Served) -> None:
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as op:
        op.post("/api/lease", json={"force": True})
        op.post("/api/reset")
        web_pid = op.get("/api/health").json()["web_pid"]
        rss0 = _web_rss_mb(web_pid)
        flood = subprocess.Popen([sys.executable, str(HOSTILE), served.url, TOKEN, "--in-flight", str(FLOOD_IN_FLIGHT),
                                  "--seconds", str(FLOOD_S)], stdout=subprocess.PIPE, text=True)
        try:
            assert flood.stdout is not None and flood.stdout.readline().strip() == "ready"
            t0 = time.perf_counter()
            r = op.post("/api/estop")
            latency_ms = (time.perf_counter() - t0) * 1e3
            state = op.get("/api/health").json()["controller"]["state"]
            rss_peak = _web_rss_mb(web_pid)
            counts = json.loads(flood.communicate(timeout=FLOOD_S + 60)[0].strip().splitlines()[-1])
        finally:
            if flood.poll() is None:
                flood.kill()
        rss1 = _web_rss_mb(web_pid)
        events = op.get("/api/events").json()
        op.post("/api/reset")
    print(f"FIGURE estop under {FLOOD_IN_FLIGHT} hostile attempts in flight: {latency_ms:.0f} ms; "
          f"flood {counts}; web RSS {rss0:.0f} -> {rss_peak:.0f} during, {rss1:.0f} MB after")
    assert r.status_code == 200 and r.json() == {"state": "tripped"}
    assert state == "tripped"  # it reached the rig: the controller latched the trip
    assert any(e["kind"] == "estop" and e["detail"]["source"] == "api-token" for e in events)
    # none got in; how many were refused rather than timed out is the host's doing (a starved
    # flood's handshakes time out: 0 refused, 1500 failed was seen at load 7)
    assert counts["accepted"] == 0 and counts["started"] >= FLOOD_IN_FLIGHT
    assert max(rss_peak, rss1) - rss0 < 100.0  # bounded (it was +788 MB for 2000 sockets)


# -- item 6: DNS rebinding -----------------------------------------------------------------------------------------
def test_foreign_host_names_are_refused_on_http_and_websocket_routes(served: Served) -> None:
    port = served.url.rsplit(":", 1)[1]
    sid = _session(served)
    with httpx.Client(base_url=served.url, timeout=30.0) as c:
        for path in ("/api/health", "/", "/login", "/docs", "/api/runs", "/openapi.json"):
            r = c.get(path, headers={"Host": f"evil.example:{port}"})
            assert r.status_code == 421 and "evil.example" in r.json()["detail"], path
        r = c.post("/api/estop", headers={"Host": "evil.example", **AUTH})
        assert r.status_code == 421
        for name in (f"127.0.0.1:{port}", f"localhost:{port}", f"{ALLOWED_NAME}:{port}"):
            assert c.get("/api/health", headers={"Host": name}).status_code == 200, name
    # websockets named for evil.example (Host and Origin), connected to our loopback port
    evil = f"ws://evil.example:{port}"
    to_us = {"host": "127.0.0.1", "port": int(port)}
    origin = {"Origin": f"http://evil.example:{port}"}
    import viser

    async def relay(headers: dict) -> int | str:
        try:
            async with websockets.connect(evil + "/", subprotocols=[f"viser-v{viser.__version__}"],
                                          additional_headers=headers, open_timeout=10, **to_us):
                return "open"
        except websockets.InvalidStatus as exc:
            return exc.response.status_code

    assert asyncio.run(_first_message(evil + "/ws/telemetry", {**origin, **AUTH}, **to_us)) == 421
    assert asyncio.run(relay({**origin, "Cookie": f"{served.cookie}={sid}"})) == 421


def test_a_refused_host_changes_nothing(served: Served) -> None:
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as op:
        op.post("/api/lease", json={"force": True})
        op.post("/api/reset")
        before = op.get("/api/runs").json()
        assert op.post("/api/runs", json={}, headers={"Host": "evil.example"}).status_code == 421
        assert op.post("/api/estop", headers={"Host": "evil.example"}).status_code == 421
        assert op.get("/api/runs").json() == before
        assert op.get("/api/health").json()["controller"]["state"] == "idle"


# -- item 7: streamed downloads --------------------------------------------------------------------------------
def test_streamed_csv_and_mat_equal_the_stored_samples(served: Served, stored: tuple[Path, int]) -> None:
    data, run_id = stored
    st = RunStore.in_dir(data, readonly=True)
    try:
        expected = st.read_samples(run_id)
    finally:
        st.close()
    assert expected.shape == (int(STORED_S / STORED_PERIOD_S), len(COLUMNS))
    with httpx.Client(base_url=served.url, timeout=120.0) as c:
        r = c.get(f"/api/runs/{run_id}/data.csv")
        assert r.status_code == 200 and "content-length" not in r.headers  # streamed (chunked)
        lines = list(csv.reader(io.StringIO(r.text)))
        assert lines[0] == csv_header(COLUMNS + GAIN_COLUMNS) and len(lines) == expected.shape[0] + 1
        got = np.array(lines[1:], dtype=float)
        np.testing.assert_allclose(got[:, :len(COLUMNS)], expected, rtol=1e-8, atol=1e-300)  # 9 significant digits
        assert (got[:, len(COLUMNS):] == [400.0, 40.0, 0.0]).all()  # the configured gains (no change in this run)
        r = c.get(f"/api/runs/{run_id}/data.mat")
        assert r.status_code == 200 and "content-length" not in r.headers
        m = load_mat(r.content)
        for j, name in enumerate(COLUMNS):
            assert np.array_equal(m[name], expected[:, j]), name  # exact: doubles as stored
        assert (m["kp"] == 400.0).all() and m["kp"].shape == (expected.shape[0],)
        assert int(m["run_id"]) == run_id and str(m["status"]) == "done"
        assert m["config"].controller.sample_time_s == STORED_PERIOD_S
        assert m["summary"].energy.periods > 0
        assert c.get("/api/runs/999999/data.csv").status_code == 404
        assert c.get("/api/runs/999999/data.mat").status_code == 404


def test_parallel_pdf_reports_queue_for_their_slots_without_holding_up_the_web_process(
        served: Served, stored: tuple[Path, int]) -> None:
    run_id = stored[1]

    async def reports_while_the_service_answers() -> list[httpx.Response]:
        # three at once: two hold the expensive slots, the third waits for one, and the service
        # answers everyone else meanwhile
        async with httpx.AsyncClient(base_url=served.url, timeout=180.0, headers=AUTH) as c:
            pdfs = [asyncio.create_task(c.get(f"/api/runs/{run_id}/report.pdf")) for _ in range(3)]
            while not all(p.done() for p in pdfs):
                assert (await c.get("/api/health", timeout=30.0)).status_code == 200
                await asyncio.wait(pdfs, timeout=0.2)
            return [p.result() for p in pdfs]

    for r in asyncio.run(reports_while_the_service_answers()):
        assert r.status_code == 200 and r.content.startswith(b"%PDF")
    rep = httpx.get(f"{served.url}/api/runs/{run_id}/report.json").json()
    assert rep["run"]["samples"] == int(STORED_S / STORED_PERIOD_S)


# -- item 10: login hardening and /docs ---------------------------------------------------------------------------
def _audits(events: list[dict], action: str) -> list[dict]:
    return [e["detail"] for e in events if e["kind"] == "audit" and e["detail"].get("action") == action]


def test_failed_logins_are_rate_limited_per_client_and_audited(served: Served) -> None:
    # from a loopback address of its own, so the other tests' logins (127.0.0.1) are not locked out
    other = httpx.HTTPTransport(local_address="127.0.0.2")
    with httpx.Client(base_url=served.url, transport=other, timeout=30.0) as c:
        codes = [c.post("/login", data={"token": f"wrong-{i}", "name": "Mallory"}, follow_redirects=False).status_code
                 for i in range(5)]
        assert codes == [401] * 5
        locked = c.post("/login", data={"token": TOKEN, "name": "Mallory"}, follow_redirects=False)  # even the right token
        assert locked.status_code == 429 and 1 <= int(locked.headers["retry-after"]) <= 60
        assert served.cookie not in locked.headers.get("set-cookie", "")
    assert httpx.post(served.url + "/login", data={"token": TOKEN, "name": "Mallory"}, follow_redirects=False).status_code == 303
    failed = [a for a in _audits(httpx.get(served.url + "/api/events?limit=1000").json(), "login_failed")
              if a["client"] == "127.0.0.2"]
    assert len(failed) == 5 and [a["locked_out"] for a in failed] == [False] * 4 + [True]


def test_logout_releases_the_lease_and_login_logout_and_lease_changes_are_audited(served: Served) -> None:
    with httpx.Client(base_url=served.url, timeout=30.0) as browser, \
            httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as op:
        op.post("/api/lease", json={"force": True})
        assert op.delete("/api/lease").json()["released"] is True
        browser.post("/login", data={"token": TOKEN, "name": "Mallory"})
        taken = browser.post("/api/lease").json()["holder"]
        assert op.post("/api/lease").status_code == 409
        op.post("/api/lease", json={"force": True})
        browser.post("/api/lease", json={"force": True})
        assert op.get("/api/lease").json()["holder"] == taken
        browser.post("/logout")
        assert op.get("/api/lease").json()["holder"] is None  # released at logout, not after 300 s
        time.sleep(0.3)
        events = op.get("/api/events?limit=1000").json()
    assert any(a["who"] == taken for a in _audits(events, "login"))
    assert _audits(events, "lease_release")[-1]["who"] == "api-token"
    assert any(a["who"] == taken and a["implicit"] is False for a in _audits(events, "lease_take"))
    overs = _audits(events, "lease_takeover")
    assert overs[-2] == {"action": "lease_takeover", "who": "api-token", "previous_holder": taken}
    assert overs[-1]["who"] == taken and overs[-1]["previous_holder"] == "api-token"
    logout = _audits(events, "logout")[-1]
    assert {k: logout[k] for k in ("action", "who", "released_lease")} == {"action": "logout", "who": taken,
                                                                          "released_lease": True}
    assert taken == "Mallory" and logout["session"].startswith("session-")  # the name, and which session


def test_docs_serve_swagger_ui_from_the_package_not_a_cdn(served: Served) -> None:
    static = Path(__file__).resolve().parents[1] / "server" / "web" / "static" / "swagger-ui"
    with httpx.Client(base_url=served.url, timeout=30.0) as c:
        page = c.get("/docs").text
        assert "/static/swagger-ui/swagger-ui-bundle.js" in page and "/static/swagger-ui/swagger-ui.css" in page
        assert "http://" not in page and "https://" not in page  # nothing fetched from elsewhere
        for name in ("swagger-ui-bundle.js", "swagger-ui.css"):
            r = c.get(f"/static/swagger-ui/{name}")
            assert r.status_code == 200 and r.content == (static / name).read_bytes()
        assert c.get("/redoc").status_code == 404  # ReDoc would load from a CDN


# -- item 11: strict types -------------------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "body", "key"), [
    ("/api/valve-test", {"muscle": True, "signal": "inlet_a"}, "muscle"),
    ("/api/valve-test", {"muscle": 1.0, "signal": "inlet_a"}, "muscle"),
    ("/api/valve-test", {"muscle": 1, "signal": "inlet_a", "pulses": 2.0}, "pulses"),
    ("/api/valve-test", {"muscle": 2, "signal": "inlet_a", "pulses": True}, "pulses"),
    ("/api/gains", {"kp": True, "kd": 40, "ki": 0}, "kp"),
    ("/api/runs", {"sensors": {"encoder_counts_per_rev": 4096.0}}, "sensors.encoder_counts_per_rev"),
    ("/api/runs", {"sensors": {"encoder_counts_per_rev": True}}, "sensors.encoder_counts_per_rev"),
    ("/api/lease", {"force": 1}, "force"),
])
def test_a_bool_or_float_for_an_int_is_refused_and_nothing_happens(served: Served, path: str, body: dict,
                                                                    key: str) -> None:
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as op:
        op.post("/api/lease", json={"force": True})
        op.post("/api/reset")
        before = (op.get("/api/events?limit=1000").json(), op.get("/api/runs").json(), op.get("/api/config").json())
        r = op.post(path, json=body)
        assert r.status_code == 422 and any(key in d for d in r.json()["detail"]), r.text
        time.sleep(0.2)
        after = (op.get("/api/events?limit=1000").json(), op.get("/api/runs").json(), op.get("/api/config").json())
        assert after == before  # no valve pulsed (no valve_test event), no run, no change
        assert op.get("/api/health").json()["controller"]["state"] == "idle"


def test_no_request_body_takes_a_bool_or_a_float_for_an_int() -> None:
    """Every int field of every request body model (also those not in the list above)."""
    import typing

    from pydantic import ValidationError

    from server.control import plans
    from server.web import schemas

    valid = {"ValveTestPlan": {"muscle": 1, "signal": "inlet_a"}, "LeakTestPlan": {},
             "GainsBody": {"kp": 1.0, "kd": 1.0, "ki": 0.0}, "LeaseBody": {},
             "IdentifyBody": {"runs": [1], "params": ["model.pendulum.m1_kg"]},
             "UseModelBody": {"values": {"model.pendulum.m1_kg": 5.4}}}
    bodies = [m for mod, base in ((schemas, schemas._Strict), (plans, plans._Plan)) for m in vars(mod).values()
              if isinstance(m, type) and issubclass(m, base) and m is not base]
    assert {m.__name__ for m in bodies} == set(valid), "a new request body: add a valid example here"
    checked = 0
    for model in bodies:
        model.model_validate(valid[model.__name__])
        for name, field in model.model_fields.items():
            ann = field.annotation
            ints = ann is int or (typing.get_origin(ann) is typing.Literal
                                  and all(type(a) is int for a in typing.get_args(ann)))
            if not ints:
                continue
            good = valid[model.__name__].get(name, field.default)
            for bad in (True, float(good)):
                with pytest.raises(ValidationError):
                    model.model_validate({**valid[model.__name__], name: bad})
                checked += 1
    assert checked >= 4  # muscle and pulses, each with true and a float
    for bad in (True, 1.0):  # run ids, a list of ints
        with pytest.raises(ValidationError):
            schemas.IdentifyBody.model_validate({**valid["IdentifyBody"], "runs": [bad]})


@pytest.mark.parametrize(("bind", "host", "allowed"), [
    ("127.0.0.1", "127.0.0.1:8000", True), ("127.0.0.1", "localhost:8000", True), ("127.0.0.1", "[::1]:8000", True),
    ("127.0.0.1", "LOCALHOST", True), ("127.0.0.1", "evil.example:8000", False), ("127.0.0.1", "", False),
    ("127.0.0.1", "127.0.0.1.evil.example", False), ("127.0.0.1", "rig1.lab.example:8000", True),
    ("192.168.1.5", "192.168.1.5:8000", True), ("192.168.1.5", "127.0.0.1:8000", False),
    ("0.0.0.0", "10.1.2.3:8000", True), ("0.0.0.0", "[fe80::1]:8000", True), ("0.0.0.0", "evil.example", False),
])
def test_allowed_hosts_name_the_bound_address_localhost_and_the_listed_names(bind: str, host: str, allowed: bool) -> None:
    from server.web.host_check import AllowedHosts

    assert AllowedHosts.from_env(bind, {"PPAM_ALLOWED_HOSTS": " rig1.lab.example , "}).allows(host) is allowed


def test_failed_login_lock_out_ends_a_minute_after_the_oldest_failure() -> None:
    from server.web.login_limit import FailedLogins

    now = [1000.0]
    limit = FailedLogins(max_failures=5, window_s=60.0, max_clients=2, clock=lambda: now[0])
    starts = []
    for _ in range(5):
        starts.append(limit.record_failure("a"))
        now[0] += 1.0
    assert starts == [False] * 4 + [True]
    assert limit.retry_after_s("a") == 55 and limit.retry_after_s("b") == 0  # 1000 + 60 - 1005; per client
    now[0] = 1060.5  # the first failure has left the window
    assert limit.retry_after_s("a") == 0
    limit.record_failure("b")
    limit.record_failure("c")  # a third client: the least recent ("a") is forgotten, memory stays bounded
    assert len(limit._failures) == 2


def test_a_long_run_reads_for_a_report_as_every_kth_tick_with_every_ticks_timing(stored: tuple[Path, int]) -> None:
    from server.runs.document import load_run_document

    data, run_id = stored
    st = RunStore.in_dir(data, readonly=True)
    try:
        full = st.read_samples(run_id)
        lateness = st.read_extras(run_id).lateness_s
        doc = load_run_document(st, run_id, max_rows=3000)
    finally:
        st.close()
    n = int(STORED_S / STORED_PERIOD_S)
    assert doc.stride == 4 and doc.stored_samples == n and doc.metadata()["samples"] == n  # ceil(10000 / 3000)
    assert np.array_equal(doc.rows, full[::4]) and doc.lateness_s.shape == (n,)
    assert np.array_equal(doc.lateness_s, lateness) and doc.summary is not None
