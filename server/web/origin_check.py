"""ASGI middleware against cross-site request forgery: a state-changing request (POST, PUT,
PATCH, DELETE) that a browser sends from a page of another origin is refused (403) before any
route sees it, whatever credentials ride along.

The session cookie alone cannot tell: browsers send a host's cookies to all its ports, and
SameSite=Strict treats http://127.0.0.1:9999 and :8000 as the same site, so a page served by
any other program on this machine could post a form (or a bodiless fetch) to /api/reset with
the operator's cookie. Browsers name the page's origin on every such request (`Origin`, and
`Sec-Fetch-Site`); it must be this service's own, i.e. the scheme and Host the request came to.
A request without either header is not a browser's (scripts, curl): its credentials decide.
"""

from __future__ import annotations

import json
from typing import Any
from urllib.parse import urlsplit

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
SAME_SITE_FETCHES = frozenset({b"same-origin", b"none"})  # "none": typed into the address bar


def foreign_origin(method: str, headers: list[tuple[bytes, bytes]], scheme: str) -> str | None:
    """Why a request is cross-origin (the text of the 403), or None when it may go on."""
    if method in SAFE_METHODS:
        return None
    found = {k: v for k, v in headers if k in (b"origin", b"host", b"sec-fetch-site")}
    host = found.get(b"host", b"").decode("latin-1").lower()
    origin = found.get(b"origin")
    if origin is not None:
        text = origin.decode("latin-1")
        parts = urlsplit(text.lower())
        if text != "null" and parts.scheme == scheme and parts.netloc == host:
            return None
        return f"cross-origin request refused: Origin {text} is not this service ({scheme}://{host})"
    site = found.get(b"sec-fetch-site")
    if site is not None and site not in SAME_SITE_FETCHES:
        return f"cross-origin request refused: Sec-Fetch-Site {site.decode('latin-1')} (not this service's page)"
    return None


class SameOriginWrites:
    def __init__(self, app: Any):
        self.app = app

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            why = foreign_origin(scope["method"], scope.get("headers", []), scope.get("scheme", "http"))
            if why is not None:
                body = json.dumps({"detail": why}).encode()
                await send({"type": "http.response.start", "status": 403,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(body)).encode())]})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)
