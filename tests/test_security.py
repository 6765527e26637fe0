"""Security of `ppam serve` beyond test_api's token checks: credentials checked before the body is
read, constant-time comparison, the bind rules at start, the dashboard websocket's cookie and
Origin checks, one lease holder, and the audit trail of operator actions in the run's events."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import websockets
from serve_process import AUTH, TOKEN, Served, free_port, wait_status

from server.web import auth as auth_mod
from server.web.auth import Authenticator, OperatorToken, SessionStore

CHANGING = [("POST", "/api/runs"), ("PUT", "/api/config"), ("PATCH", "/api/config"), ("POST", "/api/runs/{run_id}/stop"),
            ("POST", "/api/estop"), ("POST", "/api/reset"), ("POST", "/api/valve-test"), ("POST", "/api/gains"),
            ("POST", "/api/lease"), ("DELETE", "/api/lease"), ("POST", "/api/leak-test"), ("POST", "/api/identify"),
            ("POST", "/api/identify/apply"), ("POST", "/api/series"), ("POST", "/api/series/{series_id}/cancel"),
            ("POST", "/api/series/{series_id}/resume")]


def test_every_changing_route_of_the_app_needs_the_principal(served: Served) -> None:
    """No route that changes anything slips through: the schema's non-GET operations are exactly
    the list above, and each declares the bearer/cookie security and a 401."""
    spec = httpx.get(served.url + "/openapi.json").json()
    ops = sorted((m.upper(), p) for p, item in spec["paths"].items() for m in item if m != "get")
    assert ops == sorted(CHANGING)
    for method, path in CHANGING:
        op = spec["paths"][path][method.lower()]
        assert "401" in op["responses"] and op.get("security"), (method, path)


@pytest.mark.parametrize(("method", "path"), CHANGING)
@pytest.mark.parametrize("body", [b'{"not json', b"\xff\xfe", b"[]", b'{"muscle": 7, "unknown": 1}'])
def test_unauthenticated_is_401_before_the_body_is_parsed(served: Served, api: httpx.Client, method: str, path: str,
                                                          body: bytes) -> None:
    before = (api.get("/api/config").json(), len(api.get("/api/runs").json()), api.get("/api/lease").json()["holder"])
    state = api.get("/api/health").json()["controller"]["state"]
    for headers in ({}, {"Authorization": "Bearer " + TOKEN[:-1]}, {"Authorization": "Basic " + TOKEN},
                    {"Cookie": f"{served.cookie}=forged"}):
        r = api.request(method, path.format(run_id=1, series_id=1), content=body,
                        headers={"Content-Type": "application/json", **headers})
        if "Authorization" in headers and r.status_code == 429:  # wrong tokens are limited: refused before the token
            assert int(r.headers["retry-after"]) >= 1
            continue
        assert r.status_code == 401, (method, path, headers, r.status_code, r.text)
        assert r.headers.get("www-authenticate") == "Bearer"
    after = (api.get("/api/config").json(), len(api.get("/api/runs").json()), api.get("/api/lease").json()["holder"])
    assert after == before and api.get("/api/health").json()["controller"]["state"] == state


def test_unauthenticated_oversized_body_is_refused_without_being_read(api: httpx.Client) -> None:
    r = api.post("/api/runs", content=b"x" * (300 * 1024), headers={"Content-Type": "application/json"})
    assert r.status_code in (401, 413)


def test_comparisons_are_constant_time(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    real = auth_mod.hmac.compare_digest

    def spy(a, b):
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(auth_mod.hmac, "compare_digest", spy)
    a = Authenticator(OperatorToken(TOKEN, "env"), SessionStore())
    assert a.principal({"authorization": f"Bearer {TOKEN}"}, {}) is not None
    assert a.principal({"authorization": "Bearer nope"}, {}) is None
    sid = a.sessions.create()
    assert a.principal({}, {"ppam_session": sid}) is not None
    assert a.principal({}, {"ppam_session": sid[:-1]}) is None
    assert len(calls) >= 4  # every presented secret went through hmac.compare_digest
    assert all(isinstance(x, bytes) for pair in calls for x in pair)


def test_default_bind_is_loopback() -> None:
    from server.cli.main import build_parser

    assert build_parser().parse_args(["serve"]).host == "127.0.0.1"


@pytest.mark.processes  # a `ppam serve` of its own, refused
@pytest.mark.parametrize("token_env", [None, "short", "file"])
def test_binding_beyond_loopback_without_an_explicit_token_is_refused(tmp_path: Path, token_env: str | None) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PPAM_TOKEN"}
    data = tmp_path / "data"
    if token_env == "short":
        env["PPAM_TOKEN"] = "short"
    if token_env == "file":  # a token in the data dir was generated, not chosen: still refused
        data.mkdir()
        (data / "token").write_text("generated-token-generated-token\n")
    exe = Path(sys.executable).with_name("ppam")
    r = subprocess.run([str(exe), "serve", "--host", "0.0.0.0", "--port", str(free_port()), "--data", str(data)],
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr  # refused: one line, not a traceback
    assert "PPAM_TOKEN" in r.stderr and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (data / "runs.sqlite").exists()  # refused at start, before a controller (the store's owner) is spawned


def test_dashboard_websocket_needs_the_cookie_and_this_origin(served: Served) -> None:
    import viser

    ws_url = served.url.replace("http://", "ws://") + "/"
    proto = f"viser-v{viser.__version__}"
    with httpx.Client(base_url=served.url) as c:
        sid = c.post("/login", data={"token": TOKEN, "name": "Ada"}, follow_redirects=False).cookies[served.cookie]

    async def attempt(headers: dict) -> bool:
        try:
            async with websockets.connect(ws_url, subprotocols=[proto], additional_headers=headers, open_timeout=10) as ws:
                await asyncio.wait_for(ws.recv(), 10)
                return True
        except (websockets.InvalidStatus, websockets.ConnectionClosed, TimeoutError):
            return False

    assert not asyncio.run(attempt({}))
    assert not asyncio.run(attempt({"Authorization": "Bearer " + TOKEN[::-1]}))
    assert not asyncio.run(attempt({"Cookie": f"{served.cookie}={sid}", "Origin": "http://evil.example"}))
    assert asyncio.run(attempt({"Cookie": f"{served.cookie}={sid}", "Origin": served.url}))


def test_no_cors_headers_even_for_credentialed_preflight(api: httpx.Client) -> None:
    r = api.options("/api/estop", headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "POST",
                                           "Access-Control-Request-Headers": "authorization"})
    assert not any(h.startswith("access-control-") for h in r.headers)


def _audits(events: list[dict], action: str) -> list[dict]:
    return [e["detail"] for e in events if e["kind"] == "audit" and e["detail"].get("action") == action]


def test_operator_actions_are_audited_in_the_run_and_rig_events(served: Served, api: httpx.Client, op: httpx.Client) -> None:
    # between runs: config change and valve test are rig-level events
    assert op.patch("/api/config", json={"trajectory": {"amplitude_deg": 4.5}}).status_code == 200
    vt_answer = op.post("/api/valve-test", json={"muscle": 2, "signal": "exhaust_a", "pulses": 2})
    assert vt_answer.status_code == 200, vt_answer.text
    rig = api.get("/api/events").json()
    patch = _audits(rig, "config_patch")[-1]
    assert patch["who"] == "api-token" and patch["changed"]["trajectory.amplitude_deg"][1] == 4.5
    vt = _audits(rig, "valve_test")[-1]
    assert vt["who"] == "api-token" and (vt["muscle"], vt["signal"]) == (2, "exhaust_a")

    # during a run: start, gains, a lease take-over by a browser session, its stop
    run_id = op.post("/api/runs", json={"run": {"duration_s": 30.0}, "controller": {"kp": 420}}).json()["id"]
    wait_status(api, run_id, ("running",))
    assert op.post("/api/gains", json={"kp": 450, "kd": 40, "ki": 0}).status_code == 200
    with httpx.Client(base_url=served.url, timeout=30.0) as browser:
        browser.post("/login", data={"token": TOKEN, "name": "Grace Hopper"})
        assert browser.post(f"/api/runs/{run_id}/stop").status_code == 409  # an observer until it takes over
        taken = browser.post("/api/lease", json={"force": True})
        assert taken.status_code == 200
        session = taken.json()["holder"]
        assert session == "Grace Hopper"
        assert op.post(f"/api/runs/{run_id}/stop").status_code == 409  # now the token is the observer
        assert browser.post(f"/api/runs/{run_id}/stop").status_code == 200
        run = wait_status(api, run_id, ("done", "aborted", "failed"), timeout_s=60)
        assert op.post("/api/estop").status_code == 200  # never leased
        assert browser.post("/api/reset").status_code == 200
        browser.delete("/api/lease")
    time.sleep(0.3)
    events = api.get(f"/api/runs/{run_id}").json()["events"]
    start = _audits(events, "start_run")
    assert start and start[0]["who"] == "api-token" and start[0]["overrides"]["controller"]["kp"] == 420
    gains = _audits(events, "set_gains")
    assert gains and gains[0]["who"] == "api-token" and gains[0]["kp"] == 450 and gains[0]["applied_to_run"] is True
    takeover = _audits(events, "lease_takeover")
    assert takeover and takeover[0]["who"] == session and takeover[0]["previous_holder"] == "api-token"
    stop = _audits(events, "stop_run")
    assert stop and stop[0]["who"] == session
    assert any(e["kind"] == "operator_stop" for e in events) and run["status"] == "done"
    rig = api.get("/api/events").json()
    assert any(e["kind"] == "estop" and e["detail"]["source"] == "api-token" for e in rig)
    assert _audits(rig, "reset")[-1]["who"] == session


# -- cross-site requests and wrong tokens ----------------------------------------------------------------------
def _login(served: Served, name: str = "Ada") -> str:
    with httpx.Client(base_url=served.url) as c:
        return c.post("/login", data={"token": TOKEN, "name": name}, follow_redirects=False).cookies[served.cookie]


def test_a_page_of_another_port_cannot_clear_the_latch_or_stop_anything(served: Served, op: httpx.Client) -> None:
    """A form on http://127.0.0.1:9999 posting with the operator's cookie: SameSite does not
    separate ports, the Origin check does, bodiless POSTs included."""
    sid = _login(served)
    assert op.post("/api/lease", json={"force": True}).status_code == 200
    assert op.post("/api/estop").status_code == 200
    evil = {"Cookie": f"{served.cookie}={sid}", "Origin": "http://127.0.0.1:9999"}
    with httpx.Client(base_url=served.url, timeout=30.0) as c:
        for path in ("/api/reset", "/api/estop", "/api/lease", "/api/runs/1/stop", "/logout"):
            r = c.post(path, headers=evil)
            assert r.status_code == 403 and "cross-origin request refused" in r.text, (path, r.status_code, r.text)
        r = c.post("/api/reset", headers={"Cookie": f"{served.cookie}={sid}", "Sec-Fetch-Site": "same-site"})
        assert r.status_code == 403
        r = c.post("/api/runs", json={}, headers={**evil, "Origin": "null"})
        assert r.status_code == 403
    health = op.get("/api/health").json()
    assert health["controller"]["state"] == "tripped"  # the latch held
    assert op.get("/api/lease").json()["holder"] == "api-token"
    same = {"Cookie": f"{served.cookie}={sid}", "Origin": served.url}
    with httpx.Client(base_url=served.url, timeout=30.0) as c:
        assert c.post("/api/lease", json={"force": True}, headers=same).status_code == 200
        assert c.post("/api/reset", headers=same).status_code == 200  # this service's own page may


def test_the_session_cookie_is_named_for_the_port(served: Served) -> None:
    with httpx.Client(base_url=served.url) as c:
        r = c.post("/login", data={"token": TOKEN, "name": "Ada"}, follow_redirects=False)
    assert r.headers["set-cookie"].startswith(f"ppam_session_{served.port}=")


def test_wrong_bearer_tokens_are_limited_and_audited(served: Served, op: httpx.Client) -> None:
    guesser = httpx.Client(base_url=served.url, transport=httpx.HTTPTransport(local_address="127.0.0.9"), timeout=30.0)
    with guesser:
        codes = [guesser.get("/api/runs/1/report.pdf", headers={"Authorization": f"Bearer guess-{i}"}).status_code
                 for i in range(40)]
        assert codes[0] == 401 and 429 in codes and codes.count(401) < 20, codes
        locked = guesser.get("/api/runs/1/report.pdf", headers=AUTH)  # even the right one: checked first
        assert locked.status_code == 429 and int(locked.headers["retry-after"]) >= 1
    assert op.get("/api/health").status_code == 200  # another address is not locked out
    events = op.get("/api/events", params={"limit": 200}).json()
    failed = [e for e in events if e["kind"] == "audit" and e["detail"].get("action") == "token_failed"
              and e["detail"].get("client") == "127.0.0.9"]
    assert failed and failed[0]["detail"]["failures"] >= 1
