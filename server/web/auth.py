"""Who may change things: the operator token, login sessions and the FastAPI dependencies.

One secret, the operator token: from `PPAM_TOKEN`, else read from (or generated into) the data
directory's `token` file (mode 0600) and printed at start. The REST API takes it as
`Authorization: Bearer <token>`; the login page trades it for a random session id in an
HttpOnly, SameSite=Strict cookie, which the browser then sends with page loads, REST calls and
the relayed viser websocket (whose URL cannot carry a token: viser drops the query string).
Every comparison of a presented secret is constant-time (hmac.compare_digest).
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import os
import re
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from fastapi import Depends, HTTPException, Request, WebSocket, status
from fastapi.security import APIKeyCookie, HTTPAuthorizationCredentials, HTTPBearer

from server.datadir import StartRefused
from server.web.login_limit import FailedLogins, FailedTokens

TOKEN_ENV = "PPAM_TOKEN"
TOKEN_FILE = "token"
COOKIE_NAME = "ppam_session"
SESSION_TTL_S = 12 * 3600.0  # one lab day
MIN_TOKEN_CHARS = 16
# who is at the keyboard, as the login page asks; shown in the state line and the audit log
OPERATOR_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9 ._'-]{0,39}")
OPERATOR_NAME_RULE = "1-40 characters: letters, digits, spaces and . _ ' - (starting with a letter or digit)"


@dataclass(frozen=True)
class OperatorToken:
    value: str
    source: str  # "env" | "file" | "generated"


def resolve_token(data_dir: Path, environ: dict[str, str] | None = None) -> OperatorToken:
    env = os.environ if environ is None else environ
    value = env.get(TOKEN_ENV, "").strip()
    if value:
        if len(value) < MIN_TOKEN_CHARS:
            raise ValueError(f"{TOKEN_ENV} must be at least {MIN_TOKEN_CHARS} characters")
        return OperatorToken(value, "env")
    path = data_dir / TOKEN_FILE
    if path.is_file():
        stored = path.read_text().strip()
        if len(stored) >= MIN_TOKEN_CHARS:
            return OperatorToken(stored, "file")
    data_dir.mkdir(parents=True, exist_ok=True)
    value = secrets.token_urlsafe(24)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(value + "\n")
    return OperatorToken(value, "generated")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(host: str, token: OperatorToken) -> None:
    """Refuse to listen beyond this machine with a token nobody chose (it was only printed here)."""
    if not is_loopback(host) and token.source != "env":
        raise StartRefused(
            f"refusing to bind {host} (not loopback) without an explicit token: "
            f"set {TOKEN_ENV} to a secret of at least {MIN_TOKEN_CHARS} characters"
        )


def operator_name(text: str) -> str | None:
    """The operator name typed at login, tidied, or None if it breaks OPERATOR_NAME_RULE."""
    name = " ".join(text.split())
    return name if OPERATOR_NAME.fullmatch(name) else None


@dataclass(frozen=True)
class Principal:
    """Who is asking: `id` tells sessions apart (the lease), `name` is what people read (state
    line, audit log); neither is the secret itself."""

    kind: str  # "bearer" | "session"
    id: str
    name: str = ""

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", self.id)


class SessionStore:
    """Server-side sessions: the cookie holds a random id, the store its expiry and operator name."""

    def __init__(self, ttl_s: float = SESSION_TTL_S):
        self._ttl_s = ttl_s
        self._live: dict[str, tuple[float, str]] = {}  # sid -> (expiry, operator name)
        self._lock = threading.Lock()
        # called with digests() after every change: the rig process's e-stop listener checks
        # cookies against them without asking this process
        self.on_change: Callable[[list[tuple[str, str, float]]], None] | None = None

    def create(self, name: str = "operator") -> str:
        sid = secrets.token_urlsafe(32)
        with self._lock:
            self._live[sid] = (time.monotonic() + self._ttl_s, name)
        self._changed()
        return sid

    def digests(self) -> list[tuple[str, str, float]]:
        """[(sha256 hex of each live session id, operator name, expiry as wall time)]."""
        offset = time.time() - time.monotonic()
        with self._lock:
            return [(hashlib.sha256(sid.encode()).hexdigest(), name, expires + offset)
                    for sid, (expires, name) in self._live.items()]

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change(self.digests())

    def name_of(self, sid: str | None) -> str | None:
        """The operator name of a live session, None if unknown or expired."""
        if not sid:
            return None
        now = time.monotonic()
        with self._lock:
            # constant-time against every live id: the lookup itself must not leak prefixes
            match = None
            for known, entry in self._live.items():
                if hmac.compare_digest(known.encode(), sid.encode()):
                    match = (known, entry)
            if match is None:
                return None
            if match[1][0] < now:
                del self._live[match[0]]
                return None
            return match[1][1]

    def revoke(self, sid: str | None) -> None:
        with self._lock:
            gone = self._live.pop(sid or "", None)
        if gone is not None:
            self._changed()

    def revoke_principal(self, principal_id: str) -> int:
        """End every session whose principal id is `principal_id` (the dashboard's Log out,
        which knows the principal, not the cookie). Returns how many ended."""
        with self._lock:
            gone = [sid for sid in self._live if session_principal(sid).id == principal_id]
            for sid in gone:
                del self._live[sid]
        if gone:
            self._changed()
        return len(gone)

    def has_principal(self, principal_id: str) -> bool:
        now = time.monotonic()
        with self._lock:
            return any(expires >= now and session_principal(sid).id == principal_id
                       for sid, (expires, _) in self._live.items())


def session_principal(sid: str, name: str = "") -> Principal:
    # A short digest, so the lease and the audit log can tell sessions apart without storing usable ids.
    return Principal("session", "session-" + hashlib.sha256(sid.encode()).hexdigest()[:10], name)


def cookie_name(port: int | None) -> str:
    """The session cookie of the service on `port`: browsers send a host's cookies to all its
    ports, so two services on one machine must not read (or overwrite) each other's."""
    return COOKIE_NAME if port is None else f"{COOKIE_NAME}_{port}"


class Authenticator:
    def __init__(self, token: OperatorToken, sessions: SessionStore | None = None, port: int | None = None):
        self.token = token
        self.sessions = sessions or SessionStore()
        self.cookie_name = cookie_name(port)
        self.failed_logins = FailedLogins()
        self.failed_tokens = FailedTokens()  # as `Authorization` (scripts)

    def still_valid(self, who: Principal) -> bool:
        """A principal seen earlier (e.g. when a dashboard websocket opened): logged out since?"""
        return who.kind != "session" or self.sessions.has_principal(who.id)

    def token_matches(self, candidate: str) -> bool:
        return hmac.compare_digest(candidate.encode(), self.token.value.encode())

    def principal(self, headers: dict[str, str] | object, cookies: dict[str, str]) -> Principal | None:
        auth = headers.get("authorization", "")  # type: ignore[union-attr]
        scheme, _, value = auth.partition(" ")
        if scheme.lower() == "bearer" and value and self.token_matches(value.strip()):
            return Principal("bearer", "api-token")
        sid = cookies.get(self.cookie_name)
        name = self.sessions.name_of(sid)
        if sid and name is not None:
            return session_principal(sid, name)
        return None


def authenticator(conn: Request | WebSocket) -> Authenticator:
    return conn.app.state.auth


# Declared so that OpenAPI (and /docs' "Authorize") shows how to authenticate; the check itself
# is `Authenticator.principal` (constant-time), whichever of the two is presented.
bearer_scheme = HTTPBearer(auto_error=False, description="the operator token: `Authorization: Bearer <token>`")
cookie_scheme = APIKeyCookie(name=COOKIE_NAME, auto_error=False, description="the session cookie set by POST /login")


def require_principal(request: Request,
                      _bearer: HTTPAuthorizationCredentials | None = Depends(bearer_scheme),  # noqa: B008
                      _cookie: str | None = Depends(cookie_scheme)) -> Principal:  # noqa: B008
    """FastAPI dependency: the caller's identity, or 401 before anything happens (the app's
    AuthFirstRoute calls it with the request alone, before the body is read). Wrong tokens are
    limited (server/web/login_limit.py FailedTokens): 429 with Retry-After while over the limit,
    checked before the token so that a locked-out client learns nothing from trying."""
    auth = authenticator(request)
    presented = bool(request.headers.get("authorization"))
    client = request.client.host if request.client else "?"
    if presented:
        wait_s = auth.failed_tokens.retry_after_s(client)
        if wait_s:
            raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                                detail=f"too many wrong tokens: try again in {wait_s} s",
                                headers={"Retry-After": str(wait_s)})
    who = auth.principal(request.headers, request.cookies)
    if who is None and presented:
        report = auth.failed_tokens.record_failure(client)
        on_failure = getattr(request.app.state, "on_token_failure", None)
        if report is not None and on_failure is not None:
            on_failure(client, report)
    if who is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="authentication required: send 'Authorization: Bearer <token>' or log in at /login",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return who


def websocket_principal(ws: WebSocket) -> Principal | None:
    return authenticator(ws).principal(ws.headers, ws.cookies)


def same_origin(ws: WebSocket) -> bool:
    """Browsers always send Origin on websockets; a page from another site must not open ours
    (websockets are not covered by SameSite or CORS). Host itself is checked by host_check."""
    origin = ws.headers.get("origin")
    if origin is None:
        return True  # not a browser (tests, tools): the credentials check still applies
    return urlsplit(origin).netloc == ws.headers.get("host", "")
