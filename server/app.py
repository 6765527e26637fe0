"""The public FastAPI application of the web process: REST API, telemetry websocket, login
page and the relayed viser dashboard, all on one port (DESIGN.md, "HTTP").

Reads are open to anyone who can reach the port (observers); every request that changes
anything depends on `require_principal` (bearer token or session cookie) and, except the
e-stop, on holding the control lease. No CORS middleware: browsers on other origins cannot
call the API with the operator's cookie (SameSite=Strict) nor read its answers.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Annotated, Any

from fastapi import Body, Depends, FastAPI, Form, Request, WebSocket, WebSocketDisconnect, status
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response

from server.api_models import (
    PARTIAL_CONFIG_EXAMPLE,
    GainsBody,
    Health,
    LeaseBody,
    Message,
    RunCreated,
    ValveTestBody,
)
from server.auth import COOKIE_NAME, SESSION_TTL_S, Authenticator, Principal, require_principal
from server.body_limit import BodySizeLimit
from server.export import csv_text
from server.lease import LeaseHeld
from server.mat_export import mat_bytes
from server.relay import ViserRelay, viser_index_html
from server.report import report_json, report_pdf
from server.web_service import Conflict, Invalid, LabService, NotFound, Unavailable, ValveTestRequest

WEB_DIR = Path(__file__).resolve().parents[1] / "web"
MAX_BODY_BYTES = 256 * 1024  # a full configuration is ~3 kB

Operator = Annotated[Principal, Depends(require_principal)]
PartialConfig = Annotated[dict[str, Any], Body(
    description="partial configuration as nested JSON (keys as in GET /api/config); "
                "unknown keys and out-of-range values are refused with 422",
    examples=[PARTIAL_CONFIG_EXAMPLE],
)]
ERRORS = {401: {"model": Message}, 409: {"model": Message}, 422: {"model": Message}}


def create_app(service: LabService, auth: Authenticator, relay: ViserRelay | None = None,
               secure_cookie: bool = False) -> FastAPI:
    app = FastAPI(
        title="PPAM Lab", version="1.0",
        description="Configure experiments on the PPAM pendulum, run them, watch them live, test valves, "
                    "download data and energy reports. State-changing requests need "
                    "`Authorization: Bearer <token>` or the dashboard's session cookie.",
    )
    app.state.auth = auth
    app.state.service = service
    app.add_middleware(BodySizeLimit, max_bytes=MAX_BODY_BYTES)
    _errors(app)
    _api(app, service)
    _telemetry(app, service)
    _pages(app, auth, relay, secure_cookie)
    return app


def _errors(app: FastAPI) -> None:
    @app.exception_handler(Invalid)
    async def _invalid(_: Request, exc: Invalid) -> JSONResponse:
        return JSONResponse({"detail": exc.problems}, 422)

    @app.exception_handler(Conflict)
    async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_409_CONFLICT)

    @app.exception_handler(LeaseHeld)
    async def _lease(_: Request, exc: LeaseHeld) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_409_CONFLICT)

    @app.exception_handler(Unavailable)
    async def _unavailable(_: Request, exc: Unavailable) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_503_SERVICE_UNAVAILABLE)

    @app.exception_handler(NotFound)
    async def _missing(_: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_404_NOT_FOUND)


def _api(app: FastAPI, svc: LabService) -> None:
    # Controller calls block (a valve test takes ~1 s): run them in the threadpool (def, not async def).

    @app.get("/api/health", response_model=Health, tags=["service"])
    def health() -> dict:
        """Backend, web and controller pids, the controller's state and loop health, telemetry rate."""
        return svc.health()

    @app.get("/api/config", tags=["config"])
    def get_config() -> dict:
        """The configuration the next run starts from (the schema is at /api/config/schema)."""
        return svc.config.model_dump(mode="json")

    @app.get("/api/config/schema", tags=["config"])
    def config_schema() -> dict:
        from ppam_core.config import ExperimentConfig

        return ExperimentConfig.model_json_schema()

    @app.put("/api/config", tags=["config"], responses=ERRORS)
    def put_config(who: Operator, document: PartialConfig) -> dict:
        """Replace the configuration; keys left out take their defaults."""
        return svc.replace_config(document, who).model_dump(mode="json")

    @app.patch("/api/config", tags=["config"], responses=ERRORS)
    def patch_config(who: Operator, partial: PartialConfig) -> dict:
        """Change some keys of the configuration, keep the others."""
        return svc.update_config(partial, who).model_dump(mode="json")

    @app.post("/api/runs", status_code=201, response_model=RunCreated, tags=["runs"], responses=ERRORS)
    def start_run(who: Operator, partial: PartialConfig) -> dict:
        """Start a run from the configuration with `partial` applied (for this run only).
        409 while a run or test is active or the e-stop is latched."""
        return {"id": svc.start_run(partial, who)}

    @app.get("/api/runs", tags=["runs"])
    def list_runs(limit: int = 100) -> list[dict]:
        return svc.list_runs(max(1, min(limit, 1000)))

    @app.get("/api/runs/{run_id}", tags=["runs"], responses={404: {"model": Message}})
    def get_run(run_id: int) -> dict:
        """Status (queued|running|done|aborted|failed), config, events, and the energy summary when ended."""
        return svc.get_run(run_id)

    @app.post("/api/runs/{run_id}/stop", tags=["runs"], responses=ERRORS)
    def stop_run(run_id: int, who: Operator) -> dict:
        svc.stop_run(run_id, who)
        return {"stopping": run_id}

    @app.get("/api/runs/{run_id}/data.csv", tags=["downloads"], response_class=Response)
    def data_csv(run_id: int) -> Response:
        doc = svc.run_document(run_id)
        return _download(csv_text(doc.columns, doc.rows).encode(), "text/csv", f"run{run_id}.csv")

    @app.get("/api/runs/{run_id}/data.mat", tags=["downloads"], response_class=Response)
    def data_mat(run_id: int) -> Response:
        return _download(mat_bytes(svc.run_document(run_id)), "application/x-matlab-data", f"run{run_id}.mat")

    @app.get("/api/runs/{run_id}/report.pdf", tags=["downloads"], response_class=Response)
    def report_pdf_route(run_id: int) -> Response:
        return _download(report_pdf(svc.run_document(run_id)), "application/pdf", f"run{run_id}_report.pdf")

    @app.get("/api/runs/{run_id}/report.json", tags=["downloads"])
    def report_json_route(run_id: int) -> Response:
        body = json.dumps(report_json(svc.run_document(run_id)), default=float).encode()
        return _download(body, "application/json", f"run{run_id}_report.json")

    @app.post("/api/estop", tags=["control"], responses=ERRORS)
    def estop(who: Operator) -> dict:
        """Latch the safe state now (inlets closed, exhausts open, supply off). Needs no lease."""
        svc.estop(who)
        return {"state": "tripped"}

    @app.post("/api/reset", tags=["control"], responses=ERRORS)
    def reset(who: Operator) -> dict:
        """Unlatch the e-stop/interlock; 409 while its cause persists."""
        svc.reset(who)
        return {"state": "idle"}

    @app.post("/api/gains", tags=["control"], responses=ERRORS)
    def set_gains(who: Operator, body: GainsBody) -> dict:
        """PID gains, applied to a running controller at once and kept for the next runs."""
        return svc.set_gains(body.kp, body.kd, body.ki, who)

    @app.post("/api/valve-test", tags=["control"], responses=ERRORS)
    def valve_test(who: Operator, body: ValveTestBody) -> dict:
        """Pulse one valve signal of one muscle; the pressure slope against the ISO 6358 model, with verdict."""
        return svc.valve_test(ValveTestRequest(body.muscle, body.signal, body.pulses, body.pulse_s, body.gap_s), who)

    @app.get("/api/lease", tags=["control"])
    def get_lease() -> dict:
        st = svc.lease.state()
        return {"holder": st.holder, "remaining_s": st.remaining_s}

    @app.post("/api/lease", tags=["control"], responses=ERRORS)
    def take_lease(who: Operator, body: LeaseBody | None = None) -> dict:
        force = bool(body and body.force)
        if not svc.lease.acquire(who.id, force=force):
            svc.lease.require(who.id)  # raises LeaseHeld with the holder's name
        return {"holder": who.id}

    @app.delete("/api/lease", tags=["control"], responses=ERRORS)
    def release_lease(who: Operator) -> dict:
        return {"released": svc.lease.release(who.id)}


def _download(body: bytes, media_type: str, filename: str) -> Response:
    return Response(body, media_type=media_type, headers={"Content-Disposition": f'attachment; filename="{filename}"'})


def _telemetry(app: FastAPI, svc: LabService) -> None:
    @app.websocket("/ws/telemetry")
    async def telemetry(ws: WebSocket) -> None:
        """Read-only stream of the controller's decimated telemetry, one JSON object per message."""
        await ws.accept()
        sub = svc.hub.subscribe()
        try:
            if svc.hub.latest_status is not None:
                await ws.send_text(json.dumps(svc.hub.latest_status))
            while True:
                msg = await sub.queue.get()
                await ws.send_text(json.dumps(msg))
        except (WebSocketDisconnect, RuntimeError, asyncio.CancelledError):
            pass
        finally:
            svc.hub.unsubscribe(sub)


def _login_page(error: str = "") -> str:
    return (WEB_DIR / "login.html").read_text().replace("{{error}}", error)


def _pages(app: FastAPI, auth: Authenticator, relay: ViserRelay | None, secure_cookie: bool) -> None:
    @app.get("/login", response_class=HTMLResponse, include_in_schema=False)
    def login_form() -> HTMLResponse:
        return HTMLResponse(_login_page())

    @app.post("/login", include_in_schema=False)
    def login(token: Annotated[str, Form()] = "") -> Response:
        if not auth.token_matches(token.strip()):
            return HTMLResponse(_login_page("That token is not the operator token."), status.HTTP_401_UNAUTHORIZED)
        sid = auth.sessions.create()
        resp = RedirectResponse("/", status.HTTP_303_SEE_OTHER)
        resp.set_cookie(COOKIE_NAME, sid, max_age=int(SESSION_TTL_S), httponly=True, samesite="strict",
                        secure=secure_cookie, path="/")
        return resp

    @app.post("/logout", include_in_schema=False)
    def logout(request: Request) -> Response:
        auth.sessions.revoke(request.cookies.get(COOKIE_NAME))
        resp = RedirectResponse("/login", status.HTTP_303_SEE_OTHER)
        resp.delete_cookie(COOKIE_NAME, path="/")
        return resp

    @app.get("/", include_in_schema=False)
    def dashboard(request: Request) -> Response:
        if auth.principal(request.headers, request.cookies) is None:
            return RedirectResponse("/login", status.HTTP_303_SEE_OTHER)
        if relay is None:
            return HTMLResponse("<p>The dashboard is not running in this process.</p>", status.HTTP_503_SERVICE_UNAVAILABLE)
        return HTMLResponse(viser_index_html(), headers={"Cache-Control": "no-store"})

    @app.websocket("/")
    async def dashboard_socket(ws: WebSocket) -> None:
        if relay is None:
            await ws.close(code=1011)
            return
        await relay.serve(ws)
