"""The public FastAPI application of the web process: REST API, telemetry websocket, login
page and the relayed viser dashboard, all on one port (DESIGN.md, "HTTP").

Reads are open to anyone who can reach the port (observers); every request that changes
anything depends on `require_principal` (bearer token or session cookie) and, except the
e-stop, on holding the control lease. The routes are `AuthFirstRoute`s: the credentials are
checked before the body is read or parsed, so an unauthenticated request gets 401 whatever it
carries (never a 422 that would reveal what the body should look like). No CORS middleware:
browsers on other origins cannot call the API with the operator's cookie (SameSite=Strict) nor
read its answers.

Every documented status has a response model (schemathesis checks the answers against them):
401/409/413/422/503 are `Message` (`detail` a string or a list of strings naming the key).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections import OrderedDict
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Annotated, Any

from fastapi import Body, Depends, FastAPI, Form, Query, Request, WebSocket, WebSocketDisconnect, status
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response, StreamingResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from ppam_core.config import ExperimentConfig
from server.control.plans import LeakTestPlan, ValveTestPlan
from server.runs.report import report_json_text
from server.web.auth import (
    COOKIE_NAME,
    OPERATOR_NAME_RULE,
    SESSION_TTL_S,
    Authenticator,
    Principal,
    operator_name,
    require_principal,
    same_origin,
    session_principal,
    websocket_principal,
)
from server.web.body_limit import BodySizeLimit
from server.web.host_check import AllowedHosts, TrustedHost
from server.web.lab_service import Conflict, Invalid, LabService, NotFound, StorageFailed, Unavailable
from server.web.lease import LeaseHeld
from server.web.login_limit import FailedLogins
from server.web.relay import ViserRelay, viser_index_html
from server.web.routes.workspace import register_workspace
from server.web.schemas import (
    PARTIAL_CONFIG_EXAMPLE,
    Estopped,
    Event,
    GainsBody,
    GainsResult,
    Health,
    LeakTestResult,
    LeaseBody,
    LeaseReleased,
    LeaseTaken,
    LeaseView,
    Message,
    ResetDone,
    RunCreated,
    RunDetail,
    RunId,
    RunStopping,
    RunView,
    ValveTestResult,
)

log = logging.getLogger("ppam.web")
WEB_DIR = Path(__file__).resolve().parent / "static"
SWAGGER_URL = "/static/swagger-ui"
MAX_BODY_BYTES = 256 * 1024  # a full configuration is ~3 kB

Operator = Annotated[Principal, Depends(require_principal)]
PartialConfig = Annotated[dict[str, Any], Body(
    description="partial configuration as nested JSON (keys as in GET /api/config); "
                "unknown keys and out-of-range values are refused with 422",
    examples=[PARTIAL_CONFIG_EXAMPLE],
)]


def _responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    text = {401: "no or wrong token / session", 404: "no such run", 409: "not now: busy, e-stop latched, "
            "or the control lease is held by someone else", 413: "request body over 256 KiB",
            422: "bad input: each item names the key, the value and the allowed range",
            503: "the controller process is not answering (it is being restarted)",
            507: "the data directory cannot be written (disk full), or the run would not fit in its free space; "
                 "nothing was changed"}
    return {c: {"model": Message, "description": text[c]} for c in codes}


# what a state-changing endpoint may answer besides success
CONTROL = _responses(401, 409, 413, 422, 503, 507)
RUN_READ = _responses(404, 422)


class AuthFirstRoute(APIRoute):
    """An APIRoute whose endpoint depends on `require_principal` checks the credentials before
    FastAPI reads and parses the body (FastAPI parses the body before solving dependencies)."""

    def get_route_handler(self):  # noqa: ANN201 - starlette's handler type
        handler = super().get_route_handler()
        if not _needs_principal(self.dependant):
            return handler

        async def checked(request: Request) -> Response:
            require_principal(request)  # HTTPException 401 before anything is read
            return await handler(request)

        return checked


def _needs_principal(dependant: Any) -> bool:
    return any(d.call is require_principal or _needs_principal(d) for d in dependant.dependencies)


def create_app(service: LabService, auth: Authenticator, relay: ViserRelay | None = None,
               secure_cookie: bool = False, allowed_hosts: AllowedHosts | None = None) -> FastAPI:
    app = FastAPI(
        title="PPAM Lab", version="1.0", docs_url=None, redoc_url=None,  # /docs is ours, below
        description="Configure experiments on the PPAM pendulum, run them, watch them live, test valves, "
                    "download data and energy reports. State-changing requests need "
                    "`Authorization: Bearer <token>` or the dashboard's session cookie.",
    )
    app.router.route_class = AuthFirstRoute
    app.state.auth = auth
    app.add_middleware(BodySizeLimit, max_bytes=MAX_BODY_BYTES)
    # added last = outermost: a foreign Host is refused before anything else looks at it
    app.add_middleware(TrustedHost, allowed=allowed_hosts or AllowedHosts("127.0.0.1"))
    _errors(app)
    _api(app, service)
    _telemetry(app, service)
    register_workspace(app, service, auth, WEB_DIR)
    _pages(app, service, auth, relay, secure_cookie)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app


CONFIG_BODY_OPERATIONS = (("/api/config", "put"), ("/api/config", "patch"), ("/api/runs", "post"))
CONFIG_COMPONENT_PREFIX = "ConfigIn."


def _openapi(app: FastAPI) -> dict:
    """FastAPI's schema, with the configuration bodies documented as what they are: the
    configuration's own (input) JSON schema, every key optional, unknown keys refused, ranges
    given. Cross-field rules (energy.start_s < run.duration_s, |offset| + amplitude <= 30 deg,
    the sample time a multiple of 50 us, ordered bang-bang levels) are in the descriptions
    and answered with 422."""
    if app.openapi_schema is not None:
        return app.openapi_schema
    from fastapi.openapi.utils import get_openapi

    spec = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    cfg = ExperimentConfig.model_json_schema(ref_template="#/components/schemas/" + CONFIG_COMPONENT_PREFIX + "{model}")
    components = spec.setdefault("components", {}).setdefault("schemas", {})
    for name, sub in cfg.pop("$defs", {}).items():
        components[CONFIG_COMPONENT_PREFIX + name] = sub
    cfg["description"] = CONFIG_BODY_TEXT
    components[CONFIG_COMPONENT_PREFIX + "ExperimentConfig"] = cfg
    ref = {"$ref": "#/components/schemas/" + CONFIG_COMPONENT_PREFIX + "ExperimentConfig"}
    for path, method in CONFIG_BODY_OPERATIONS:
        op = spec["paths"][path][method]
        op["requestBody"] = {"required": True, "content": {"application/json": {
            "schema": ref, "examples": {"partial": {"value": PARTIAL_CONFIG_EXAMPLE}}}}}
    app.openapi_schema = spec
    return spec


CONFIG_BODY_TEXT = (
    "A configuration as nested JSON; every key is optional (PUT: missing keys take their defaults; PATCH and "
    "POST /api/runs: missing keys keep the current values). Unknown keys and out-of-range values are refused "
    "with 422 naming the key and range, as are the cross-field rules: energy.start_s < run.duration_s, "
    "|trajectory.offset_deg| + trajectory.amplitude_deg <= 30, model.pneumatics.valve_delay_s < "
    "controller.sample_time_s, controller.sample_time_s a multiple of 50 us, controller.ps_min_nm < ps_max_nm, "
    "bang-bang levels a <= b <= c < d <= e <= f."
)


def _errors(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _request_invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": request_problems(exc)}, 422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == status.HTTP_400_BAD_REQUEST:
            # FastAPI's "error parsing the body" (e.g. not UTF-8): bad input is 422 throughout
            return JSONResponse({"detail": [f"body: {exc.detail} (expected a UTF-8 JSON document)"]}, 422)
        if exc.status_code == status.HTTP_405_METHOD_NOT_ALLOWED:
            # Starlette names the methods of the first route with this path; list all of them
            allowed: set[str] = set()
            for route in app.router.routes:
                methods = getattr(route, "methods", None)
                regex = getattr(route, "path_regex", None)
                if methods and regex is not None and regex.match(request.url.path):
                    allowed |= set(methods)
            exc = StarletteHTTPException(exc.status_code, exc.detail, headers={"Allow": ", ".join(sorted(allowed))})
        return await http_exception_handler(request, exc)

    @app.exception_handler(Invalid)
    async def _invalid(_: Request, exc: Invalid) -> JSONResponse:
        return JSONResponse({"detail": exc.problems}, 422)

    def _as_status(code: int):
        async def handler(_: Request, exc: Exception) -> JSONResponse:
            return JSONResponse({"detail": str(exc)}, code)
        return handler

    for error, code in ((Conflict, status.HTTP_409_CONFLICT), (LeaseHeld, status.HTTP_409_CONFLICT),
                        (Unavailable, status.HTTP_503_SERVICE_UNAVAILABLE), (NotFound, status.HTTP_404_NOT_FOUND),
                        (StorageFailed, status.HTTP_507_INSUFFICIENT_STORAGE)):
        app.add_exception_handler(error, _as_status(code))


def _api(app: FastAPI, svc: LabService) -> None:
    # Controller calls block (a valve test takes ~1 s): run them in the threadpool (def, not async def).
    estop_threads = ThreadPoolExecutor(max_workers=2, thread_name_prefix="ppam-estop")

    @app.get("/api/health", response_model=Health, tags=["service"])
    def health() -> dict:
        """Backend, web and controller pids, the controller's state and loop health, telemetry rate."""
        return svc.health()

    @app.get("/api/config", response_model=ExperimentConfig, tags=["config"])
    def get_config() -> dict:
        """The configuration the next run starts from (the schema is at /api/config/schema)."""
        return svc.config.model_dump(mode="json")

    @app.get("/api/config/schema", tags=["config"])
    def config_schema() -> dict:
        return ExperimentConfig.model_json_schema()

    @app.put("/api/config", response_model=ExperimentConfig, tags=["config"], responses=CONTROL)
    def put_config(who: Operator, document: PartialConfig) -> dict:
        """Replace the configuration; keys left out take their defaults."""
        return svc.replace_config(document, who, strict=True).model_dump(mode="json")

    @app.patch("/api/config", response_model=ExperimentConfig, tags=["config"], responses=CONTROL)
    def patch_config(who: Operator, partial: PartialConfig) -> dict:
        """Change some keys of the configuration, keep the others."""
        return svc.update_config(partial, who, strict=True).model_dump(mode="json")

    @app.post("/api/runs", status_code=201, response_model=RunCreated, tags=["runs"], responses=CONTROL)
    def start_run(who: Operator, partial: PartialConfig) -> dict:
        """Start a run from the configuration with `partial` applied (for this run only).
        409 while a run or test is active or the e-stop is latched."""
        return {"id": svc.start_run(partial, who, strict=True)}

    @app.get("/api/runs", response_model=list[RunView], tags=["runs"], responses=_responses(422))
    def list_runs(limit: Annotated[int, Query(ge=1, le=1000, description="at most this many, newest first")] = 100,
                  ) -> list[dict]:
        return svc.list_runs(limit)

    @app.get("/api/runs/{run_id}", response_model=RunDetail, tags=["runs"], responses=RUN_READ)
    def get_run(run_id: RunId) -> dict:
        """Status (queued|running|done|aborted|failed), config, events, and the energy summary when ended."""
        return svc.get_run(run_id)

    @app.post("/api/runs/{run_id}/stop", response_model=RunStopping, tags=["runs"],
              responses={**CONTROL, **_responses(404)})
    def stop_run(run_id: RunId, who: Operator) -> dict:
        svc.stop_run(run_id, who)
        return {"stopping": run_id}

    @app.get("/api/runs/{run_id}/data.csv", tags=["downloads"], response_class=Response,
             responses={200: {"content": {"text/csv": {}}}, **RUN_READ})
    def data_csv(run_id: RunId) -> Response:
        """Streamed from the database in batches: a long run never sits in memory whole."""
        return _streamed(svc.csv_stream(run_id), "text/csv", f"run{run_id}.csv")

    @app.get("/api/runs/{run_id}/data.mat", tags=["downloads"], response_class=Response,
             responses={200: {"content": {"application/x-matlab-data": {}}}, **RUN_READ})
    def data_mat(run_id: RunId) -> Response:
        """MATLAB 5 file, streamed like data.csv."""
        return _streamed(svc.mat_stream(run_id), "application/x-matlab-data", f"run{run_id}.mat")

    # One thread renders every report, in turn: waiting requests queue here (not in worker
    # threads), and matplotlib reuses one thread's memory instead of growing one arena per thread.
    pdf_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ppam-report")

    @app.get("/api/runs/{run_id}/report.pdf", tags=["downloads"], response_class=Response,
             responses={200: {"content": {"application/pdf": {}}}, **RUN_READ})
    async def report_pdf_route(run_id: RunId) -> Response:
        """Rendered one at a time (queued); plots of long runs show every k-th tick."""
        body = await asyncio.get_running_loop().run_in_executor(pdf_thread, svc.report_pdf, run_id)
        return _download(body, "application/pdf", f"run{run_id}_report.pdf")

    @app.get("/api/runs/{run_id}/report.json", tags=["downloads"], response_class=Response,
             responses={200: {"content": {"application/json": {"schema": {"type": "object"}}}}, **RUN_READ})
    def report_json_route(run_id: RunId) -> Response:
        doc = svc.run_document(run_id, max_rows=1)  # the report states no samples, only their count
        body = report_json_text(doc).encode()
        return _download(body, "application/json", f"run{run_id}_report.json")

    @app.post("/api/estop", response_model=Estopped, tags=["control"], responses=_responses(401, 413, 422, 503))
    async def estop(who: Operator) -> dict:
        """Latch the safe state now (inlets closed, exhausts open, supply off). Needs no lease."""
        # its own threads: a worker pool busy with downloads and reports must not delay a stop
        await asyncio.get_running_loop().run_in_executor(estop_threads, svc.estop, who)
        return {"state": "tripped"}

    @app.post("/api/reset", response_model=ResetDone, tags=["control"], responses=CONTROL)
    def reset(who: Operator) -> dict:
        """Unlatch the e-stop/interlock; 409 while its cause persists."""
        svc.reset(who)
        return {"state": "idle"}

    @app.post("/api/gains", response_model=GainsResult, tags=["control"], responses=CONTROL)
    def set_gains(who: Operator, body: GainsBody) -> dict:
        """PID gains, applied to a running controller at once and kept for the next runs."""
        return svc.set_gains(body.kp, body.kd, body.ki, who)

    @app.post("/api/valve-test", response_model=ValveTestResult, tags=["control"], responses=CONTROL)
    def valve_test(who: Operator, body: ValveTestPlan) -> dict:
        """Pulse one valve signal of one muscle; the pressure slope against the ISO 6358 model, with verdict."""
        return svc.valve_test(body, who)

    @app.post("/api/leak-test", response_model=LeakTestResult, tags=["control"], responses=CONTROL)
    def leak_test(who: Operator, body: LeakTestPlan) -> dict:
        """Fill both muscles, close every valve, and judge `muscle`'s pressure slope (of P (V/V0)^n, bar/s,
        ~0 when tight; both muscles when none is named) against the tolerance. 409 while a run or test
        is active or the e-stop is latched."""
        return svc.leak_test(body, who)

    @app.get("/api/lease", response_model=LeaseView, tags=["control"])
    def get_lease() -> dict:
        st = svc.lease.state()
        return {"holder": st.holder, "remaining_s": st.remaining_s}

    @app.post("/api/lease", response_model=LeaseTaken, tags=["control"], responses=_responses(401, 409, 413, 422))
    def take_lease(who: Operator, body: LeaseBody | None = None) -> dict:
        """Take the control lease (renew it if yours); `force` takes it over from its holder (audited)."""
        svc.take_lease(who, force=bool(body and body.force))
        return {"holder": who.name}

    @app.delete("/api/lease", response_model=LeaseReleased, tags=["control"], responses=_responses(401, 413))
    def release_lease(who: Operator) -> dict:
        return {"released": svc.release_lease(who)}

    @app.get("/api/events", response_model=list[Event], tags=["service"], responses=_responses(422))
    def rig_events(limit: Annotated[int, Query(ge=1, le=1000, description="the newest this many")] = 100,
                   ) -> list[dict]:
        """Rig-level events (no run active): the audit of operator actions between runs, e.g. config
        changes, lease take-overs, resets, valve tests. A run's own events are in GET /api/runs/{id}."""
        return svc.rig_events(limit)


def request_problems(exc: RequestValidationError) -> list[str]:
    """FastAPI's validation errors as the API's other 422s: `key = value: message` strings."""
    out = []
    for err in exc.errors():
        loc = [str(p) for p in err.get("loc", ()) if p not in ("body",)]
        key = ".".join(loc) or "body"
        if err.get("type") == "extra_forbidden":
            out.append(f"unknown key '{key}'")
            continue
        value = err.get("input")
        shown = "" if isinstance(value, dict | list) or value is None else f" = {value!r}"[:120]
        out.append(f"{key}{shown}: {err.get('msg', 'invalid')}")
    return out


def _download(body: bytes, media_type: str, filename: str) -> Response:
    return Response(body, media_type=media_type, headers={"Content-Disposition": f'attachment; filename="{filename}"'})


def _streamed(pieces: Iterator[bytes], media_type: str, filename: str) -> StreamingResponse:
    return StreamingResponse(pieces, media_type=media_type,
                             headers={"Content-Disposition": f'attachment; filename="{filename}"'})


class _EncodedOnce:
    """Every viewer gets the same message object from the hub: serialise it once, not once per
    viewer (50 viewers at 50 Hz would otherwise be 2500 json.dumps a second in the web process)."""

    def __init__(self, size: int = 512):
        self._cache: OrderedDict[int, tuple[dict, str]] = OrderedDict()
        self._size = size

    def __call__(self, msg: dict) -> str:
        hit = self._cache.get(id(msg))
        if hit is not None and hit[0] is msg:  # the entry keeps msg alive, so its id is not reused
            return hit[1]
        text = json.dumps(msg)
        self._cache[id(msg)] = (msg, text)
        if len(self._cache) > self._size:
            self._cache.popitem(last=False)
        return text


WS_POLICY_VIOLATION = 1008  # no or wrong credentials, other Origin (sent before accept: HTTP 403)
WS_TRY_AGAIN_LATER = 1013  # PPAM_MAX_VIEWERS reached
WS_TOO_SLOW = 4000  # the viewer fell behind its bounded queue and was dropped
CLOSE_TIMEOUT_S = 2.0  # a viewer that does not read may not read our close frame either


def _telemetry(app: FastAPI, svc: LabService) -> None:
    encode = _EncodedOnce()  # used from the event loop's thread only

    @app.websocket("/ws/telemetry")
    async def telemetry(ws: WebSocket) -> None:
        """Read-only stream of the controller's decimated telemetry, one JSON object per message.
        Needs the session cookie or the bearer token and, from a browser, this Origin; at most
        PPAM_MAX_VIEWERS at once; a viewer that falls behind is dropped (close code 4000)."""
        if websocket_principal(ws) is None or not same_origin(ws):
            await ws.close(code=WS_POLICY_VIOLATION, reason="log in first")  # refused before accept
            return
        sub = svc.hub.subscribe()
        await ws.accept()
        if sub is None:
            await ws.close(code=WS_TRY_AGAIN_LATER,
                           reason=f"too many telemetry viewers ({svc.hub.max_viewers}, PPAM_MAX_VIEWERS)")
            return
        pump = asyncio.create_task(_pump_telemetry(ws, sub.queue, svc.hub.latest_status, encode))
        behind = asyncio.create_task(sub.behind.wait())
        try:
            done, _ = await asyncio.wait({pump, behind}, return_when=asyncio.FIRST_COMPLETED)
            if behind in done:
                pump.cancel()
                client = f"{ws.client.host}:{ws.client.port}" if ws.client else "?"
                log.warning("telemetry viewer %s dropped: %d messages behind", client, sub.queue.qsize())
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(ws.close(code=WS_TOO_SLOW, reason="too slow: fell behind"),
                                           CLOSE_TIMEOUT_S)
        finally:
            for task in (pump, behind):
                task.cancel()
            await asyncio.gather(pump, behind, return_exceptions=True)
            svc.hub.unsubscribe(sub)


async def _pump_telemetry(ws: WebSocket, queue: asyncio.Queue, first: dict | None, encode: _EncodedOnce) -> None:
    try:
        if first is not None:
            await ws.send_text(encode(first))
        while True:
            await ws.send_text(encode(await queue.get()))
    except (WebSocketDisconnect, RuntimeError, OSError):
        return  # the viewer went away: the endpoint unsubscribes it


def _login_page(error: str = "") -> str:
    return (WEB_DIR / "login.html").read_text().replace("{{error}}", error)


ANONYMOUS = Principal("anonymous", "anonymous")


def _client(request: Request) -> str:
    return request.client.host if request.client else "?"


def _pages(app: FastAPI, svc: LabService, auth: Authenticator, relay: ViserRelay | None, secure_cookie: bool) -> None:
    failed = FailedLogins()

    @app.get("/login", response_class=HTMLResponse, include_in_schema=False)
    def login_form() -> HTMLResponse:
        return HTMLResponse(_login_page())

    @app.post("/login", include_in_schema=False)
    def login(request: Request, token: Annotated[str, Form()] = "", name: Annotated[str, Form()] = "") -> Response:
        client = _client(request)
        wait_s = failed.retry_after_s(client)
        if wait_s:  # checked before the token: a locked-out client learns nothing from trying
            return HTMLResponse(_login_page(f"Too many wrong tokens: try again in {wait_s} s."),
                                status.HTTP_429_TOO_MANY_REQUESTS, headers={"Retry-After": str(wait_s)})
        if not auth.token_matches(token.strip()):
            locked = failed.record_failure(client)
            svc.audit("login_failed", ANONYMOUS, client=client, locked_out=locked)
            return HTMLResponse(_login_page("That token is not the operator token."), status.HTTP_401_UNAUTHORIZED)
        operator = operator_name(name)
        if operator is None:
            return HTMLResponse(_login_page(f"Operator name: {OPERATOR_NAME_RULE}."), status.HTTP_422_UNPROCESSABLE_ENTITY)
        sid = auth.sessions.create(operator)
        svc.audit("login", session_principal(sid, operator), client=client)
        resp = RedirectResponse("/", status.HTTP_303_SEE_OTHER)
        resp.set_cookie(COOKIE_NAME, sid, max_age=int(SESSION_TTL_S), httponly=True, samesite="strict",
                        secure=secure_cookie, path="/")
        return resp

    @app.post("/logout", include_in_schema=False)
    def logout(request: Request) -> Response:
        sid = request.cookies.get(COOKIE_NAME)
        name = auth.sessions.name_of(sid)
        if sid and name is not None:
            who = session_principal(sid, name)
            svc.logout(who)
        auth.sessions.revoke(sid)
        resp = RedirectResponse("/login", status.HTTP_303_SEE_OTHER)
        resp.delete_cookie(COOKIE_NAME, path="/")
        return resp

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        """Swagger UI from the package's own files (no CDN: labs are often offline, and the token
        is typed into this page)."""
        return get_swagger_ui_html(openapi_url=app.openapi_url or "/openapi.json", title=f"{app.title}: API",
                                   swagger_js_url=f"{SWAGGER_URL}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{SWAGGER_URL}/swagger-ui.css",
                                   swagger_favicon_url=f"{SWAGGER_URL}/favicon-32x32.png")

    app.mount(SWAGGER_URL, StaticFiles(directory=WEB_DIR / "swagger-ui"), name="swagger-ui")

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
