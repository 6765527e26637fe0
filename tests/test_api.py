"""The HTTP API against a real `ppam serve` (uvicorn on loopback, simulated rig, controller
process), with httpx: auth, validation, runs and downloads, e-stop latch, valve test, lease,
telemetry websocket, relay authentication, size limit, no CORS."""

from __future__ import annotations

import asyncio
import json

import httpx
import pytest
import websockets
from mat_reader import load_mat
from serve_process import AUTH, TOKEN, Served, wait_status

from ppam_core.records import COLUMNS
from server.runs.export import GAIN_COLUMNS, csv_header


def run_count(api: httpx.Client) -> int:
    return len(api.get("/api/runs").json())


def test_health_names_backend_and_controller(api: httpx.Client) -> None:
    h = api.get("/api/health").json()
    assert h["status"] == "ok" and h["backend"] == "sim"
    assert isinstance(h["controller_pid"], int) and h["controller_pid"] != h["web_pid"]
    assert h["controller"]["state"] in ("idle", "tripped")


def test_an_idle_connection_outlives_the_clients_keepalive_so_a_reused_one_is_never_reset(served: Served) -> None:
    """httpx drops a pooled connection after 5 s idle (its keepalive_expiry). Were the server to
    close idle connections at 5 s as well (uvicorn's default), a request sent on a connection
    just as the server closes it is reset ("Connection reset by peer", seen on a loaded host).
    Past the client's expiry, the server still answers on the same connection."""
    import socket
    import time
    from urllib.parse import urlsplit

    url = urlsplit(served.url)
    request = f"GET /api/health HTTP/1.1\r\nHost: {url.netloc}\r\n\r\n".encode()
    with socket.create_connection((url.hostname, url.port), timeout=30.0) as sock, sock.makefile("rb") as replies:
        for attempt in range(2):
            sock.sendall(request)
            status = replies.readline()
            assert status.startswith(b"HTTP/1.1 200"), (attempt, status)  # b"" when the server had closed it
            headers = dict(line.decode().rstrip().split(": ", 1) for line in iter(replies.readline, b"\r\n"))
            replies.read(int(headers["content-length"]))
            if attempt == 0:
                time.sleep(httpx.Limits().keepalive_expiry + 1.0)  # idle past the client's own expiry


@pytest.mark.parametrize(("method", "path", "body"), [
    ("POST", "/api/runs", {}), ("PUT", "/api/config", {}), ("PATCH", "/api/config", {"run": {"duration_s": 9}}),
    ("POST", "/api/runs/1/stop", None), ("POST", "/api/estop", None), ("POST", "/api/reset", None),
    ("POST", "/api/valve-test", {"muscle": 1, "signal": "inlet_a"}), ("POST", "/api/gains", {"kp": 1, "kd": 1, "ki": 0}),
    ("POST", "/api/lease", {"force": True}), ("POST", "/api/leak-test", {"muscle": 1}),
])
def test_changes_need_the_token(api: httpx.Client, method: str, path: str, body: dict | None) -> None:
    before_runs, before_cfg = run_count(api), api.get("/api/config").json()
    before_state = api.get("/api/health").json()["controller"]["state"]
    for headers in ({}, {"Authorization": "Bearer wrong-token-wrong-token"}, {"Authorization": TOKEN}):
        r = api.request(method, path, json=body, headers=headers)
        # wrong tokens are limited: past a few, 429 (refused before the token is even compared)
        assert r.status_code == 401 or (headers and r.status_code == 429), (method, path, headers, r.text)
    assert run_count(api) == before_runs
    assert api.get("/api/config").json() == before_cfg
    assert api.get("/api/health").json()["controller"]["state"] == before_state


def test_bad_input_is_422_naming_field_and_range_and_nothing_starts(api: httpx.Client, op: httpx.Client) -> None:
    before = run_count(api)
    r = op.post("/api/runs", json={"trajectory": {"frequency_hz": 9.0}})
    assert r.status_code == 422
    assert "trajectory.frequency_hz" in r.text and "[0.1, 4]" in r.text
    r = op.post("/api/runs", json={"trajectory": {"frequency": 2.0}})
    assert r.status_code == 422 and "unknown key 'trajectory.frequency'" in r.text
    r = op.post("/api/runs", json={"controller": {"sample_time_s": 0.5}})
    assert r.status_code == 422 and "controller.sample_time_s" in r.text and "[0.001, 0.01]" in r.text
    r = op.post("/api/valve-test", json={"muscle": 3, "signal": "inlet_a"})
    assert r.status_code == 422 and "muscle" in r.text
    r = op.patch("/api/config", json={"model": {"pneumatics": {"supply_bar_abs": 50}}})
    assert r.status_code == 422 and "model.pneumatics.supply_bar_abs" in r.text
    assert run_count(api) == before
    assert api.get("/api/config").json()["model"]["pneumatics"]["supply_bar_abs"] == 7.0


def test_config_patch_put_roundtrip(api: httpx.Client, op: httpx.Client) -> None:
    r = op.patch("/api/config", json={"trajectory": {"amplitude_deg": 4.0}})
    assert r.status_code == 200 and r.json()["trajectory"]["amplitude_deg"] == 4.0
    assert api.get("/api/config").json()["trajectory"]["amplitude_deg"] == 4.0
    r = op.put("/api/config", json={"run": {"duration_s": 6.0}})
    assert r.status_code == 200
    cfg = api.get("/api/config").json()
    assert cfg["trajectory"]["amplitude_deg"] == 5.0 and cfg["run"]["duration_s"] == 6.0  # PUT replaces
    assert "properties" in api.get("/api/config/schema").json()


def test_run_to_done_with_summary_and_downloads(api: httpx.Client, op: httpx.Client) -> None:
    r = op.post("/api/runs", json={"trajectory": {"frequency_hz": 2.0}, "run": {"duration_s": 2.0},
                                   "energy": {"start_s": 1.0}})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    assert op.post("/api/runs", json={}).status_code == 409  # one run at a time
    run = wait_status(api, run_id, ("done", "aborted", "failed"))
    assert run["status"] == "done", run
    assert run["summary"]["energy"]["per_period"]["exergy_in_j"]["total"] > 0
    assert run["config"]["trajectory"]["frequency_hz"] == 2.0
    assert any(e["kind"] == "start" for e in run["events"])
    assert run["samples"] == 1000  # 2 s at 2 ms: every tick stored
    assert run_id in [x["id"] for x in api.get("/api/runs").json()]

    csv = api.get(f"/api/runs/{run_id}/data.csv")
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    lines = csv.text.strip().splitlines()
    assert lines[0].split(",") == csv_header(COLUMNS + GAIN_COLUMNS) and len(lines) == 1001

    mat = load_mat(api.get(f"/api/runs/{run_id}/data.mat").content)
    assert mat["theta_rad"].shape == (1000,)
    assert mat["config"].trajectory.frequency_hz == 2.0

    assert api.get(f"/api/runs/{run_id}/report.pdf").status_code == 401  # a report is logged-in work
    pdf = api.get(f"/api/runs/{run_id}/report.pdf", headers=AUTH)
    assert pdf.status_code == 200 and pdf.content.startswith(b"%PDF")
    rep = api.get(f"/api/runs/{run_id}/report.json").json()
    assert rep["run"]["id"] == run_id and rep["summary"]["tracking"]["rms_error_deg"] >= 0
    assert api.get("/api/runs/999999").status_code == 404


def test_stop_ends_the_run(api: httpx.Client, op: httpx.Client) -> None:
    run_id = op.post("/api/runs", json={"run": {"duration_s": 30.0}}).json()["id"]
    wait_status(api, run_id, ("running",))
    assert op.post(f"/api/runs/{run_id}/stop").status_code == 200
    run = wait_status(api, run_id, ("done", "aborted", "failed"), timeout_s=60)
    assert run["status"] == "done" and run["samples"] < 15000
    assert any(e["kind"] == "operator_stop" for e in run["events"])
    assert op.post(f"/api/runs/{run_id}/stop").status_code == 409


def test_estop_latches_until_reset(api: httpx.Client, op: httpx.Client) -> None:
    run_id = op.post("/api/runs", json={"run": {"duration_s": 30.0}}).json()["id"]
    wait_status(api, run_id, ("running",))
    assert op.post("/api/estop").status_code == 200
    run = wait_status(api, run_id, ("done", "aborted", "failed"), timeout_s=60)
    assert run["status"] == "aborted"
    assert api.get("/api/health").json()["controller"]["state"] == "tripped"
    before = run_count(api)
    assert op.post("/api/runs", json={}).status_code == 409
    assert run_count(api) == before
    assert op.post("/api/reset").status_code == 200
    assert api.get("/api/health").json()["controller"]["state"] == "idle"
    # the aborted run still downloads, with the energy of its recorded part
    assert api.get(f"/api/runs/{run_id}/data.csv").status_code == 200
    estops = [e for e in api.get(f"/api/runs/{run_id}").json()["events"] if e["kind"] == "estop"]
    assert estops and estops[0]["detail"]["source"] == "api-token"


def test_valve_test_reports_slope_and_verdict(api: httpx.Client, op: httpx.Client) -> None:
    r = op.post("/api/valve-test", json={"muscle": 1, "signal": "inlet_a"})
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["pass"] is True
    assert res["pressure_slope_bar_s"] > 0 and res["expected_slope_bar_s"] > 0
    assert len(res["samples"]["t_s"]) == len(res["samples"]["p_bar_abs"]) > 10
    # the nominal rig's valve: its fitted C is the configured 25 Std.l/min/bar (valve_c x valve_c_scale[0] = 1)
    c = res["conductance"]
    assert c["key"] == "model.pneumatics.valve_c_scale[0]" and c["nominal_c_std_l_min_bar"] == 25.0
    assert abs(c["c_std_l_min_bar"] - 25.0) <= 0.05 * 25.0 and c["verdict"] == "within tolerance", c
    stored = api.get(f"/api/runs/{res['run_id']}").json()  # every tick of the test, for ppam identify
    assert stored["summary"]["kind"] == "valve_test" and stored["samples"] > 10
    assert stored["kind"] == "valve_test" and res["loop"]["ticks"] == stored["samples"]  # timed like a run
    listed = {r["id"]: r["kind"] for r in api.get("/api/runs").json()}
    assert listed[res["run_id"]] == "valve_test" and set(listed.values()) <= {"run", "valve_test", "leak_test",
                                                                              "rig_check", "calibration"}


def test_leak_test_reports_the_closed_muscle_pressure_slope_and_verdict(api: httpx.Client, op: httpx.Client) -> None:
    for body, key in (({"muscle": 3}, "muscle"), ({"muscle": 1, "fill_bar_abs": 5.0}, "fill_bar_abs"),
                      ({"muscle": 1, "hold_s": 0.0}, "hold_s")):
        bad = op.post("/api/leak-test", json=body)
        assert bad.status_code == 422 and key in bad.text, bad.text
    r = op.post("/api/leak-test", json={"muscle": 2, "fill_bar_abs": 2.5, "hold_s": 1.0})
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["muscle"] == 2 and res["pass"] is True
    # the simulated rig's muscles are tight: P (V/V0)^n of a closed muscle stays put (valve_model), so its
    # slope is sensor noise only, far inside the 20 mbar/s tolerance
    assert abs(res["pressure_slope_bar_s"]) < res["tolerance_bar_s"] / 4
    assert res["pressure_slope_bar_s"] == -res["muscle2"]["decay_bar_s"]
    assert len(res["samples"]["t_s"]) == len(res["samples"]["p2_bar_abs"]) > 10
    audit = [e["detail"] for e in api.get("/api/events").json()
             if e["kind"] == "audit" and e["detail"].get("action") == "leak_test"]
    assert audit and audit[-1]["who"] == "api-token" and audit[-1]["muscle"] == 2 and audit[-1]["passed"] is True


def test_gains_change(api: httpx.Client, op: httpx.Client) -> None:
    r = op.post("/api/gains", json={"kp": 500, "kd": 45, "ki": 0})
    assert r.status_code == 200, r.text
    assert api.get("/api/config").json()["controller"]["kp"] == 500
    assert op.post("/api/gains", json={"kp": -1, "kd": 45, "ki": 0}).status_code == 422


def test_one_operator_holds_the_lease(served: Served, api: httpx.Client, op: httpx.Client) -> None:
    with httpx.Client(base_url=served.url, timeout=30.0) as browser:
        assert browser.post("/login", data={"token": TOKEN, "name": "Ada"}).status_code in (200, 303)
        r = browser.post("/api/lease", json={"force": True})
        assert r.status_code == 200 and r.json()["holder"] == "Ada"
        assert api.get("/api/lease").json()["holder"] == "Ada"
        refused = op.patch("/api/config", json={"run": {"duration_s": 7.0}})
        assert refused.status_code == 409 and "observer" in refused.text
        assert api.get("/api/config").json()["run"]["duration_s"] != 7.0
        # the e-stop is never leased
        assert op.post("/api/estop").status_code == 200
        assert browser.post("/api/reset").status_code == 200
        assert browser.delete("/api/lease").json()["released"] is True
    assert op.post("/api/lease").status_code == 200


def test_login_page_and_dashboard_need_the_session(served: Served) -> None:
    with httpx.Client(base_url=served.url, timeout=30.0) as c:
        r = c.get("/", follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/login"
        assert "Operator token" in c.get("/login").text
        assert "Operator name" in c.get("/login").text
        bad = c.post("/login", data={"token": "nope", "name": "Ada"}, follow_redirects=False)
        assert bad.status_code == 401 and served.cookie not in bad.headers.get("set-cookie", "")
        for name in ("", "   ", "<script>", "x" * 41):
            nameless = c.post("/login", data={"token": TOKEN, "name": name}, follow_redirects=False)
            assert nameless.status_code == 422 and "Operator name: 1-40 characters" in nameless.text
            assert served.cookie not in nameless.headers.get("set-cookie", "")
        ok = c.post("/login", data={"token": TOKEN, "name": "Ada Lovelace"}, follow_redirects=False)
        assert ok.status_code == 303
        cookie = ok.headers["set-cookie"]
        assert "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
        page = c.get("/")
        assert page.status_code == 200 and "<html" in page.text.lower()


def test_relay_websocket_needs_the_cookie_and_passes_the_subprotocol(served: Served) -> None:
    import viser

    ws_url = served.url.replace("http://", "ws://") + "/"
    proto = f"viser-v{viser.__version__}"

    async def attempt(cookie: str | None) -> str | None:
        headers = {"Cookie": f"{served.cookie}={cookie}"} if cookie else {}
        try:
            async with websockets.connect(ws_url, subprotocols=[proto], additional_headers=headers, open_timeout=10) as ws:
                await asyncio.wait_for(ws.recv(), 10)  # viser sends its initial state
                return ws.subprotocol
        except (websockets.InvalidStatus, websockets.ConnectionClosed):
            return None

    assert asyncio.run(attempt(None)) is None
    assert asyncio.run(attempt("forged-session-id")) is None
    with httpx.Client(base_url=served.url) as c:
        sid = c.post("/login", data={"token": TOKEN, "name": "Ada"}, follow_redirects=False).cookies[served.cookie]
    assert asyncio.run(attempt(sid)) == proto


def test_telemetry_websocket_streams_decimated_samples(served: Served, api: httpx.Client, op: httpx.Client) -> None:
    ws_url = served.url.replace("http://", "ws://") + "/ws/telemetry"
    run_id = op.post("/api/runs", json={"run": {"duration_s": 4.0}}).json()["id"]

    async def collect(n: int) -> list[dict]:
        """The run's first n telemetry messages (counted, not timed: the host sets the pace)."""
        out = []
        async with websockets.connect(ws_url, additional_headers={"Authorization": f"Bearer {TOKEN}"}) as ws:
            while len(out) < n:
                m = json.loads(await asyncio.wait_for(ws.recv(), 30))
                if m["kind"] == "telemetry" and m.get("run_id") == run_id:
                    out.append(m)
        return out

    wait_status(api, run_id, ("running",))
    samples = asyncio.run(collect(40))
    for key in ("t_s", "theta_deg", "theta_des_deg", "p1_bar", "p2_bar", "p1_des_bar", "p2_des_bar", "ps_nm",
                "torque_nm", "torque_des_nm", "signals", "tripped"):
        assert key in samples[-1]
    ts = [m["t_s"] for m in samples]
    assert ts == sorted(ts) and len(set(ts)) == len(ts)
    # decimated to 50 Hz in run time: every 10th tick of 2 ms, i.e. t_s = 10 k * 2 ms - 2 ms
    ticks = [round((t + 0.002) / 0.002) for t in ts]
    assert all(k % 10 == 0 for k in ticks), ticks
    wait_status(api, run_id, ("done", "aborted", "failed"))


def test_oversized_body_is_refused(op: httpx.Client) -> None:
    big = {"trajectory": {"kind": "sine"}, "padding": "x" * (300 * 1024)}
    assert op.post("/api/runs", json=big).status_code == 413


def test_no_cors_and_openapi(api: httpx.Client) -> None:
    r = api.options("/api/runs", headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "POST"})
    assert "access-control-allow-origin" not in r.headers
    r = api.get("/api/health", headers={"Origin": "http://evil.example"})
    assert "access-control-allow-origin" not in r.headers
    spec = api.get("/openapi.json").json()
    for path in ("/api/health", "/api/config", "/api/runs", "/api/runs/{run_id}", "/api/runs/{run_id}/data.csv",
                 "/api/runs/{run_id}/data.mat", "/api/runs/{run_id}/report.pdf", "/api/runs/{run_id}/report.json",
                 "/api/runs/{run_id}/stop", "/api/estop", "/api/reset", "/api/valve-test", "/api/leak-test"):
        assert path in spec["paths"], path
    assert api.get("/docs").status_code == 200


# -- bad input: refused whole, nothing half-applied ------------------------------------------------------------
def _config_file(served: Served) -> str:
    path = served.data_dir / "config.toml"
    return path.read_text() if path.exists() else ""


@pytest.mark.parametrize(("method", "path"), [("PATCH", "/api/config"), ("PUT", "/api/config"), ("POST", "/api/runs")])
@pytest.mark.parametrize("body", [
    {"run": {"duration_s": 3.0}, "trajectory": {"frequency_hz": 9.0}},  # one valid key, one out of range
    {"run": {"duration_s": 3.0}, "trajectory": {"frequency": 2.0}},  # one valid, one unknown
    {"run": {"duration_s": "3.0"}},  # a number as text: the API takes JSON types as they are
    {"sensors": {"ideal": 0}},  # 0 is not false
    {"run": {"duration_s": 3.0}, "energy": {"start_s": 5.0}},  # each in range, together not
    {"model": {"pendulum": {"discs": [{"name": "x", "mass_kg": 99}]}}},
])
def test_a_refused_change_changes_nothing(served: Served, api: httpx.Client, op: httpx.Client, method: str,
                                          path: str, body: dict) -> None:
    before_cfg, before_file, before_runs = api.get("/api/config").json(), _config_file(served), run_count(api)
    r = op.request(method, path, json=body)
    assert r.status_code == 422, r.text
    assert all(isinstance(p, str) for p in r.json()["detail"])
    assert api.get("/api/config").json() == before_cfg
    assert _config_file(served) == before_file
    assert run_count(api) == before_runs
    assert api.get("/api/health").json()["controller"]["run_id"] is None


@pytest.mark.parametrize("raw", [
    b'{"run": {"duration_s": 3', b"[1, 2]", b"42", b'"text"', b"\xff\xfe not utf-8",
    b'{"run": {"duration_s": NaN}}', b'{"run": {"duration_s": Infinity}}', b"[" * 100_000 + b"]" * 100_000,
    b'{"a":' * 20_000 + b"1" + b"}" * 20_000,
])
def test_malformed_bodies_are_422_never_5xx(api: httpx.Client, op: httpx.Client, raw: bytes) -> None:
    before_cfg, before_runs = api.get("/api/config").json(), run_count(api)
    for method, path in (("PATCH", "/api/config"), ("PUT", "/api/config"), ("POST", "/api/runs"),
                         ("POST", "/api/gains"), ("POST", "/api/valve-test"), ("POST", "/api/lease"),
                         ("POST", "/api/leak-test")):
        r = op.request(method, path, content=raw, headers={"Content-Type": "application/json"})
        assert r.status_code == 422, (method, path, raw[:40], r.status_code, r.text[:200])
    assert api.get("/api/config").json() == before_cfg and run_count(api) == before_runs


def test_a_run_partial_is_for_that_run_only(api: httpx.Client, op: httpx.Client) -> None:
    before = api.get("/api/config").json()
    r = op.post("/api/runs", json={"run": {"duration_s": 0.3}, "energy": {"start_s": 0.1},
                                   "trajectory": {"amplitude_deg": 3.0}})
    assert r.status_code == 201, r.text
    run = wait_status(api, r.json()["id"], ("done", "aborted", "failed"))
    assert run["config"]["trajectory"]["amplitude_deg"] == 3.0
    assert api.get("/api/config").json() == before


def test_oversized_bodies_change_nothing(served: Served, api: httpx.Client, op: httpx.Client) -> None:
    before_cfg, before_file = api.get("/api/config").json(), _config_file(served)
    big = {"run": {"duration_s": 3.0}, "padding": "x" * (300 * 1024)}
    assert op.patch("/api/config", json=big).status_code == 413
    assert op.put("/api/config", json=big).status_code == 413

    def chunks():  # streamed without Content-Length: counted as it arrives
        yield b'{"run": {"duration_s": 3.0}, "padding": "'
        for _ in range(40):
            yield b"x" * 8192
        yield b'"}'

    r = op.patch("/api/config", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    assert api.get("/api/config").json() == before_cfg and _config_file(served) == before_file
