"""The pages: login and logout, the API's /docs, and the relayed viser dashboard at /."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Form, Request, WebSocket, status
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from server.web.auth import (
    OPERATOR_NAME_RULE,
    SESSION_TTL_S,
    Principal,
    authenticator,
    operator_name,
    session_principal,
)
from server.web.deps import Lab, lab_service
from server.web.estop_button import with_estop_button
from server.web.relay import ViserRelay, viser_index_html

WEB_DIR = Path(__file__).resolve().parents[1] / "static"
DASHBOARD_ADDITIONS = WEB_DIR / "dashboard_page.html"  # label links and layout for viser's page
SWAGGER_URL = "/static/swagger-ui"
ANONYMOUS = Principal("anonymous", "anonymous")


def _login_page(error: str = "") -> str:
    return (WEB_DIR / "login.html").read_text().replace("{{error}}", error)


def _client(request: Request) -> str:
    return request.client.host if request.client else "?"


def pages_router(relay: ViserRelay | None, secure_cookie: bool) -> APIRouter:
    """`relay`: the dashboard's viser server behind our auth (None: no dashboard in this process)."""
    router = APIRouter(include_in_schema=False)

    @router.get("/login", response_class=HTMLResponse)
    def login_form() -> HTMLResponse:
        return HTMLResponse(_login_page())

    @router.post("/login")
    def login(svc: Lab, request: Request, token: Annotated[str, Form()] = "",
              name: Annotated[str, Form()] = "") -> Response:
        auth = authenticator(request)
        client = _client(request)
        wait_s = auth.failed_logins.retry_after_s(client)
        if wait_s:  # checked before the token: a locked-out client learns nothing from trying
            return HTMLResponse(_login_page(f"Too many wrong tokens: try again in {wait_s} s."),
                                status.HTTP_429_TOO_MANY_REQUESTS, headers={"Retry-After": str(wait_s)})
        if not auth.token_matches(token.strip()):
            locked = auth.failed_logins.record_failure(client)
            svc.audit("login_failed", ANONYMOUS, client=client, locked_out=locked)
            return HTMLResponse(_login_page("That token is not the operator token."), status.HTTP_401_UNAUTHORIZED)
        operator = operator_name(name)
        if operator is None:
            return HTMLResponse(_login_page(f"Operator name: {OPERATOR_NAME_RULE}."), status.HTTP_422_UNPROCESSABLE_ENTITY)
        sid = auth.sessions.create(operator)
        svc.audit("login", session_principal(sid, operator), client=client)
        resp = RedirectResponse("/", status.HTTP_303_SEE_OTHER)
        resp.set_cookie(auth.cookie_name, sid, max_age=int(SESSION_TTL_S), httponly=True, samesite="strict",
                        secure=secure_cookie, path="/")
        return resp

    @router.post("/logout")
    def logout(svc: Lab, request: Request) -> Response:
        auth = authenticator(request)
        sid = request.cookies.get(auth.cookie_name)
        name = auth.sessions.name_of(sid)
        if sid and name is not None:
            svc.logout(session_principal(sid, name))
        auth.sessions.revoke(sid)
        resp = RedirectResponse("/login", status.HTTP_303_SEE_OTHER)
        resp.delete_cookie(auth.cookie_name, path="/")
        return resp

    @router.get("/docs")
    def docs(request: Request) -> HTMLResponse:
        """Swagger UI from the package's own files (no CDN: labs are often offline, and the token
        is typed into this page)."""
        app = request.app
        return get_swagger_ui_html(openapi_url=app.openapi_url or "/openapi.json", title=f"{app.title}: API",
                                   swagger_js_url=f"{SWAGGER_URL}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{SWAGGER_URL}/swagger-ui.css",
                                   swagger_favicon_url=f"{SWAGGER_URL}/favicon-32x32.png")

    @router.get("/")
    def dashboard(request: Request) -> Response:
        if authenticator(request).principal(request.headers, request.cookies) is None:
            return RedirectResponse("/login", status.HTTP_303_SEE_OTHER)
        if relay is None:
            return HTMLResponse("<p>The dashboard is not running in this process.</p>", status.HTTP_503_SERVICE_UNAVAILABLE)
        page = with_estop_button(viser_index_html(), lab_service(request).health_cache.get()[0].get("estop_url"),
                                 DASHBOARD_ADDITIONS.read_text())
        return HTMLResponse(page, headers={"Cache-Control": "no-store"})

    @router.websocket("/")
    async def dashboard_socket(ws: WebSocket) -> None:
        if relay is None:
            await ws.close(code=1011)
            return
        await relay.serve(ws)

    return router
