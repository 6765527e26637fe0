"""The public FastAPI application of the web process: REST API, telemetry websocket, login
page and the relayed viser dashboard, all on one port (DESIGN.md, "HTTP").

Reads are open to anyone who can reach the port (observers), except the expensive ones
(comparisons with the simulation, PDF reports: logged in, a few at a time); every request that
changes anything depends on `require_principal` (bearer token or session cookie) and, except the
e-stop, on holding the control lease; a browser may send those only from this service's own
pages (`SameOriginWrites`: Origin checked, bodiless POSTs included). The routes are APIRouters
in `server.web.routes`, one per area, whose endpoints take the lab service and the caller as
dependencies (`server.web.deps`, overridable in tests) and check credentials before the body is
read. No CORS middleware: browsers on other origins cannot read the API's answers.

Every documented status has a response model (schemathesis checks the answers against them):
401/409/413/422/503 are `Message` (`detail` a string or a list of strings naming the key).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request, status
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from ppam_core.config import ExperimentConfig
from server.web.auth import Authenticator
from server.web.body_limit import BodySizeLimit
from server.web.host_check import AllowedHosts, TrustedHost
from server.web.lab_service import Conflict, Invalid, LabService, NotFound, StorageFailed, Unavailable
from server.web.lease import LeaseHeld
from server.web.origin_check import SameOriginWrites
from server.web.relay import ViserRelay
from server.web.routes.config import config_router
from server.web.routes.control import control_router
from server.web.routes.identify import identify_router
from server.web.routes.pages import ANONYMOUS, SWAGGER_URL, WEB_DIR, pages_router
from server.web.routes.runs import runs_router
from server.web.routes.series import series_router
from server.web.routes.service import service_router
from server.web.routes.telemetry import telemetry_router
from server.web.routes.workspace import workspace_router
from server.web.schemas import PARTIAL_CONFIG_EXAMPLE
from server.web.work_gate import Busy

MAX_BODY_BYTES = 256 * 1024  # a full configuration is ~3 kB


def create_app(service: LabService, auth: Authenticator, relay: ViserRelay | None = None,
               secure_cookie: bool = False, allowed_hosts: AllowedHosts | None = None,
               heartbeat: tuple[Callable[[], None], float] | None = None) -> FastAPI:
    """`heartbeat`: (beat, period_s), called on the event loop at that rate for the app's life: the
    rig process's deadman (server/control/deadman.py) then sees this loop stop, whatever stops it."""
    app = FastAPI(
        title="PPAM Lab", version="1.0", docs_url=None, redoc_url=None,  # /docs is ours, below
        lifespan=_beating(*heartbeat) if heartbeat is not None else None,
        description="Configure experiments on the PPAM pendulum, run them, watch them live, test valves, "
                    "download data and energy reports. State-changing requests need "
                    "`Authorization: Bearer <token>` or the dashboard's session cookie.",
    )
    app.state.auth = auth
    app.state.lab_service = service
    # wrong tokens are audited (the first, then their count at most every 10 s per client), on a
    # thread of its own: the check runs on the event loop, which must not wait on the rig process
    audits = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ppam-audit")
    app.state.on_token_failure = lambda client, failures: audits.submit(
        service.audit, "token_failed", ANONYMOUS, client=client, failures=failures)
    app.add_middleware(BodySizeLimit, max_bytes=MAX_BODY_BYTES)
    app.add_middleware(SameOriginWrites)  # a page of another origin changes nothing, body or not
    # added last = outermost: a foreign Host is refused before anything else looks at it
    app.add_middleware(TrustedHost, allowed=allowed_hosts or AllowedHosts("127.0.0.1"))
    _errors(app)
    for router in (service_router(), config_router(), runs_router(), control_router(), identify_router(),
                   telemetry_router(), workspace_router(), series_router(), pages_router(relay, secure_cookie)):
        app.include_router(router)
    app.mount(SWAGGER_URL, StaticFiles(directory=WEB_DIR / "swagger-ui"), name="swagger-ui")
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app


def _beating(beat: Callable[[], None], period_s: float):
    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        async def beat_forever() -> None:
            while True:
                beat()
                await asyncio.sleep(period_s)

        task = asyncio.create_task(beat_forever())
        try:
            yield
        finally:
            task.cancel()

    return lifespan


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

    @app.exception_handler(Busy)
    async def _busy(_: Request, exc: Busy) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_503_SERVICE_UNAVAILABLE,
                            headers={"Retry-After": str(exc.retry_after_s)})

    def _as_status(code: int):
        async def handler(_: Request, exc: Exception) -> JSONResponse:
            return JSONResponse({"detail": str(exc)}, code)
        return handler

    for error, code in ((Conflict, status.HTTP_409_CONFLICT), (LeaseHeld, status.HTTP_409_CONFLICT),
                        (Unavailable, status.HTTP_503_SERVICE_UNAVAILABLE), (NotFound, status.HTTP_404_NOT_FOUND),
                        (StorageFailed, status.HTTP_507_INSUFFICIENT_STORAGE)):
        app.add_exception_handler(error, _as_status(code))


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
