"""The web routes' dependencies: the lab service and the caller. `create_app` puts the service
into `app.state`; every route reaches it, and the operator principal, through FastAPI's
dependency injection, so a test can replace either with `app.dependency_overrides`.

`AuthFirstRoute` is the route class of every router: credentials are checked before FastAPI
reads and parses the body (it parses the body before solving dependencies), so an
unauthenticated request gets 401 whatever it carries, never a 422 that would reveal what the
body should look like.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request, Response
from fastapi.routing import APIRoute
from starlette.requests import HTTPConnection

from server.web.auth import Principal, require_principal
from server.web.lab_service import LabService
from server.web.schemas import Message


def lab_service(conn: HTTPConnection) -> LabService:
    return conn.app.state.lab_service


Lab = Annotated[LabService, Depends(lab_service)]
Operator = Annotated[Principal, Depends(require_principal)]


class AuthFirstRoute(APIRoute):
    """An APIRoute whose endpoint depends on `require_principal` checks the credentials before
    the body is read. An override of `require_principal` (tests) replaces this check too."""

    def get_route_handler(self):  # noqa: ANN201 - starlette's handler type
        handler = super().get_route_handler()
        if not _needs_principal(self.dependant):
            return handler

        async def checked(request: Request) -> Response:
            if require_principal not in request.app.dependency_overrides:
                require_principal(request)  # HTTPException 401 before anything is read
            return await handler(request)

        return checked


def _needs_principal(dependant: Any) -> bool:
    return any(d.call is require_principal or _needs_principal(d) for d in dependant.dependencies)


ERROR_TEXT = {
    401: "no or wrong token / session",
    403: "a browser page of another origin (Origin or Sec-Fetch-Site): cross-site requests change nothing",
    404: "no such run",
    429: "too many wrong tokens from this client (or from all): Retry-After says when to try again",
    409: "not now: busy, e-stop latched, or the control lease is held by someone else",
    413: "request body over 256 KiB", 422: "bad input: each item names the key, the value and the allowed range",
    503: "the rig process is not answering (it is being restarted), or too many expensive requests at once "
         "(Retry-After says when to try again)",
    507: "the data directory cannot be written (disk full), or the run would not fit in its free space; "
         "nothing was changed",
}


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI entries for the error statuses a route may answer (all of them `Message`); a route that
    takes credentials (401) may also answer 429 (wrong tokens limited)."""
    codes = (*codes, 429) if 401 in codes and 429 not in codes else codes
    return {c: {"model": Message, "description": ERROR_TEXT[c]} for c in codes}


# what a state-changing endpoint may answer besides success
CONTROL = error_responses(401, 403, 409, 413, 422, 503, 507)
RUN_READ = error_responses(404, 422)
# a comparison or report: logged-in callers only, a few at a time (server/web/work_gate.py)
EXPENSIVE_READ = error_responses(401, 404, 422, 503)
