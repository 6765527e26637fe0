"""ASGI middleware against DNS rebinding: only requests whose Host names this service are served.

A page on `evil.example` whose DNS name is re-pointed at 127.0.0.1 reaches our port from the
operator's browser with `Host: evil.example`; the browser treats it as that site's origin, so
SameSite cookies and Origin checks alone do not stop it reading the API. We answer such a
request 421 (Misdirected Request) on HTTP and refuse the websocket handshake (the same 421 where
the server supports websocket denial responses, else a close before accept, i.e. HTTP 403),
on every route, the viser relay included.

Allowed: the address `ppam serve` is bound to, `localhost`, the loopback addresses when bound to
loopback, and the names in `PPAM_ALLOWED_HOSTS` (comma-separated, e.g. `rig1.lab.example`).
Bound to a wildcard address (0.0.0.0, ::) any IP literal is allowed too: a rebinding attack
needs a DNS name, and the machine's own addresses are not known in advance.
"""

from __future__ import annotations

import ipaddress
import json
import os
from collections.abc import Iterable
from typing import Any

ALLOWED_HOSTS_ENV = "PPAM_ALLOWED_HOSTS"
WILDCARDS = ("0.0.0.0", "::", "")
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
MISDIRECTED = 421


def host_name(header: str) -> str:
    """`Host` without its port, lower case; IPv6 literals without brackets."""
    value = header.strip().lower()
    if value.startswith("["):
        return value[1:].split("]", 1)[0]
    if value.count(":") == 1:
        return value.split(":", 1)[0]
    return value


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


def _is_loopback(name: str) -> bool:
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return name == "localhost"


class AllowedHosts:
    def __init__(self, bind_host: str, extra: Iterable[str] = ()):
        bound = host_name(bind_host) if bind_host not in WILDCARDS else bind_host
        self.any_ip = bound in WILDCARDS
        names = {"localhost", *(n.strip().lower() for n in extra if n.strip())}
        if not self.any_ip:
            names.add(bound)
            if _is_loopback(bound):
                names.update(LOOPBACK_NAMES)
        self.names = frozenset(names)

    @classmethod
    def from_env(cls, bind_host: str, environ: dict[str, str] | None = None) -> AllowedHosts:
        env = os.environ if environ is None else environ
        return cls(bind_host, env.get(ALLOWED_HOSTS_ENV, "").split(","))

    def allows(self, header: str | None) -> bool:
        if not header:
            return False
        name = host_name(header)
        return name in self.names or (self.any_ip and _is_ip(name))


class TrustedHost:
    """Starlette's TrustedHostMiddleware answers 400 with a body on websocket scopes too, which
    not every server can send; this one refuses websockets the way the server can."""

    def __init__(self, app: Any, allowed: AllowedHosts):
        self.app = app
        self.allowed = allowed

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        host = next((v.decode("latin-1") for k, v in scope.get("headers", []) if k == b"host"), None)
        if self.allowed.allows(host):
            await self.app(scope, receive, send)
            return
        body = json.dumps({"detail": f"Host {host!r} is not served here (DNS rebinding guard); "
                                     f"allowed: {', '.join(sorted(self.allowed.names))} "
                                     f"(add names to {ALLOWED_HOSTS_ENV})"}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
        if scope["type"] == "http":
            await send({"type": "http.response.start", "status": MISDIRECTED, "headers": headers})
            await send({"type": "http.response.body", "body": body})
            return
        await receive()  # websocket.connect
        if "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", "status": MISDIRECTED, "headers": headers})
            await send({"type": "websocket.http.response.body", "body": body})
        else:
            await send({"type": "websocket.close", "code": 1008, "reason": "host not allowed"})
