"""The e-stop's own door into the rig process: a tiny HTTP listener on its own socket and thread,
so that no load on the web process (a flood of requests, 20 000 idle connections, a frozen or
dying event loop) stands between an operator and the safe state.

    POST /estop     Authorization: Bearer <token>, or the dashboard's session cookie
                    -> 200 {"state": "tripped", "trip": {...}}    (401 / 403 / 421 otherwise)
    GET  /state     -> 200 {"state", "activity", "run_id", "trip"}   (no credentials, like /api/health)
    OPTIONS /estop  the CORS preflight of the dashboard's page (another port = another origin)

It speaks just enough HTTP/1.1 for that: one request per connection, the head at most
MAX_HEAD_BYTES within HEAD_TIMEOUT_S of the connection, a body of at most MAX_BODY_BYTES
(ignored). One thread multiplexes every connection (selectors), so a slow or silent client
costs a slot, never the thread; at MAX_CONNECTIONS the oldest connection is dropped to make room,
so a flood of idle sockets cannot lock the next e-stop out. Host must be an allowed name with
this listener's port; a browser's Origin must be the dashboard's (or this listener's own).

Sessions: the web process owns the login sessions and pushes their sha256 digests (with the
operator's name and expiry) here when they change (`set_sessions`); the cookie a browser presents
is checked against them, so the listener never calls back into the web process.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import json
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http.cookies import CookieError, SimpleCookie
from urllib.parse import urlsplit

from server.control.rt_priority import elevated_priority

MAX_CONNECTIONS = 64
MAX_HEAD_BYTES = 8192
MAX_BODY_BYTES = 4096
HEAD_TIMEOUT_S = 2.0
SEND_TIMEOUT_S = 1.0
SELECT_S = 0.5
AUTH_FAILURE_REPORT_S = 60.0  # failed credentials are audited at most once a minute (with their count)


@dataclass(frozen=True)
class EstopEndpoint:
    """Where the listener binds and whom it serves. `port` 0: any free port (the bound one is
    reported back). `dashboard_port`: the web process's public port, whose pages may call it."""

    host: str
    port: int
    dashboard_port: int
    token: str
    cookie_name: str
    allowed_hosts: frozenset[str] = field(default_factory=lambda: frozenset({"127.0.0.1", "localhost", "::1"}))
    any_ip: bool = False  # bound to a wildcard address: any IP literal names this machine

    def allows_host(self, name: str) -> bool:
        if name in self.allowed_hosts:
            return True
        try:
            ipaddress.ip_address(name)
        except ValueError:
            return False
        return self.any_ip

    def url(self, bound_port: int) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{bound_port}/estop"


@dataclass
class _Conn:
    sock: socket.socket
    opened: float
    data: bytearray = field(default_factory=bytearray)


@dataclass(frozen=True)
class Request:
    method: str
    path: str
    headers: dict[str, str]


class EstopListener:
    """`estop(source) -> dict`: trips the rig (the answer's body); `state() -> dict`: for GET /state;
    `audit(kind, detail)`: stores an event (failed credentials)."""

    def __init__(self, endpoint: EstopEndpoint, estop: Callable[[str], dict], state: Callable[[], dict],
                 audit: Callable[[str, dict], None] | None = None, max_connections: int = MAX_CONNECTIONS):
        self.endpoint = endpoint
        self._estop, self._state, self._audit = estop, state, audit or (lambda kind, detail: None)
        self.max_connections = max_connections
        self._sessions: dict[str, tuple[str, float]] = {}  # sha256(sid) -> (operator name, expiry wall time)
        self._slock = threading.Lock()
        self._sock = socket.create_server((endpoint.host, endpoint.port), family=_family(endpoint.host),
                                          backlog=128, reuse_port=False)
        self._sock.setblocking(False)
        self.port: int = self._sock.getsockname()[1]
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._sock, selectors.EVENT_READ, None)
        self._conns: dict[int, _Conn] = {}
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._main, name="ppam-estop", daemon=True)
        self.auth_failures = 0
        self.dropped = 0  # connections closed to make room, or for taking too long
        self._failures_reported = 0
        self._next_report = 0.0

    @property
    def url(self) -> str:
        return self.endpoint.url(self.port)

    def start(self) -> EstopListener:
        self._thread.start()
        return self

    def close(self) -> None:
        self._quit.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        for c in list(self._conns.values()):
            c.sock.close()
        self._sel.close()
        self._sock.close()

    def set_sessions(self, sessions: list[tuple[str, str, float]]) -> None:
        """The web process's live sessions: [(sha256 hex of the session id, name, expiry wall time)]."""
        with self._slock:
            self._sessions = {digest: (name, float(expires)) for digest, name, expires in sessions}

    # -- the thread ---------------------------------------------------------------------------------
    def _main(self) -> None:
        with elevated_priority():
            while not self._quit.is_set():
                for key, _ in self._sel.select(SELECT_S):
                    if key.data is None:
                        self._accept()
                    else:
                        self._readable(key.data)
                self._expire(time.monotonic())

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # out of descriptors: make room, take the next one on the next round
                self._drop_oldest()
                return
            if len(self._conns) >= self.max_connections:
                self._drop_oldest()
            sock.setblocking(False)
            conn = _Conn(sock, time.monotonic())
            self._conns[sock.fileno()] = conn
            self._sel.register(sock, selectors.EVENT_READ, conn)

    def _drop_oldest(self) -> None:
        if self._conns:
            self._close(min(self._conns.values(), key=lambda c: c.opened))
            self.dropped += 1

    def _expire(self, now: float) -> None:
        for c in [c for c in self._conns.values() if now - c.opened > HEAD_TIMEOUT_S]:
            self._close(c)
            self.dropped += 1

    def _close(self, conn: _Conn) -> None:
        self._conns.pop(conn.sock.fileno(), None)
        try:
            self._sel.unregister(conn.sock)
        except (KeyError, ValueError):
            pass
        conn.sock.close()

    def _readable(self, conn: _Conn) -> None:
        try:
            chunk = conn.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
        if not chunk:
            self._close(conn)
            return
        conn.data += chunk
        end = conn.data.find(b"\r\n\r\n")
        if end < 0:
            if len(conn.data) > MAX_HEAD_BYTES:
                self._answer(conn, 431, {"detail": f"request head over {MAX_HEAD_BYTES} bytes"})
            return
        if end > MAX_HEAD_BYTES:
            self._answer(conn, 431, {"detail": f"request head over {MAX_HEAD_BYTES} bytes"})
            return
        req = parse_head(bytes(conn.data[:end]))
        if req is None:
            self._answer(conn, 400, {"detail": "not an HTTP/1.1 request"})
            return
        try:
            length = int(req.headers.get("content-length", "0") or 0)
        except ValueError:
            length = -1
        if not 0 <= length <= MAX_BODY_BYTES:
            self._answer(conn, 413, {"detail": f"body over {MAX_BODY_BYTES} bytes (the e-stop takes none)"})
            return
        if len(conn.data) < end + 4 + length:
            return  # the rest of the (ignored) body is still coming
        self._handle(conn, req)

    # -- requests -------------------------------------------------------------------------------------
    def _handle(self, conn: _Conn, req: Request) -> None:
        if not self._host_allowed(req.headers.get("host", "")):
            self._answer(conn, 421, {"detail": "unknown Host for the e-stop listener"})
            return
        origin = req.headers.get("origin")
        if origin is not None and not self._origin_allowed(origin):
            self._answer(conn, 403, {"detail": f"Origin {origin} is not this lab's dashboard"})
            return
        cors = {} if origin is None else {"Access-Control-Allow-Origin": origin,
                                           "Access-Control-Allow-Credentials": "true", "Vary": "Origin"}
        path = req.path.split("?", 1)[0]
        if path == "/state" and req.method in ("GET", "HEAD"):
            self._answer(conn, 200, self._state(), cors)
        elif path in ("/estop", "/api/estop") and req.method == "OPTIONS":
            self._answer(conn, 204, None, {**cors, "Access-Control-Allow-Methods": "POST",
                                           "Access-Control-Allow-Headers": "authorization",
                                           "Access-Control-Max-Age": "600"})
        elif path in ("/estop", "/api/estop") and req.method == "POST":
            who = self._principal(req.headers)
            if who is None:
                self._auth_failed()
                self._answer(conn, 401, {"detail": "authentication required: 'Authorization: Bearer <token>' "
                                                   "or the dashboard's session cookie"},
                             {**cors, "WWW-Authenticate": "Bearer"})
                return
            try:
                body = self._estop(who)
            except Exception as exc:  # noqa: BLE001 - the caller must hear that the stop did not land
                self._answer(conn, 503, {"detail": f"e-stop failed: {type(exc).__name__}: {exc}"}, cors)
                return
            self._answer(conn, 200, body, cors)
        elif path in ("/estop", "/api/estop", "/state"):
            self._answer(conn, 405, {"detail": f"{req.method} not allowed here"},
                         {"Allow": "POST, OPTIONS" if path != "/state" else "GET, HEAD"})
        else:
            self._answer(conn, 404, {"detail": "this listener serves POST /estop and GET /state only"})

    def _host_allowed(self, host: str) -> bool:
        parts = urlsplit("//" + host)
        try:
            port = parts.port
        except ValueError:
            return False
        return self.endpoint.allows_host(parts.hostname or "") and port == self.port

    def _origin_allowed(self, origin: str) -> bool:
        parts = urlsplit(origin)
        try:
            port = parts.port
        except ValueError:
            return False
        return (parts.scheme in ("http", "https") and self.endpoint.allows_host(parts.hostname or "")
                and port in (self.endpoint.dashboard_port, self.port))

    def _principal(self, headers: dict[str, str]) -> str | None:
        scheme, _, value = headers.get("authorization", "").partition(" ")
        if scheme.lower() == "bearer" and value and hmac.compare_digest(value.strip().encode(),
                                                                        self.endpoint.token.encode()):
            return "api-token"
        sid = _cookie(headers.get("cookie", ""), self.endpoint.cookie_name)
        if not sid:
            return None
        digest = hashlib.sha256(sid.encode()).hexdigest()
        with self._slock:
            match = None
            for known, entry in self._sessions.items():  # constant-time against every live digest
                if hmac.compare_digest(known, digest):
                    match = entry
        if match is None or match[1] < time.time():
            return None
        return match[0]

    def _auth_failed(self) -> None:
        self.auth_failures += 1
        now = time.monotonic()
        if now >= self._next_report:
            self._next_report = now + AUTH_FAILURE_REPORT_S
            count, self._failures_reported = self.auth_failures - self._failures_reported, self.auth_failures
            try:
                self._audit("estop_auth_failed", {"failures": count, "total": self.auth_failures})
            except Exception:  # noqa: BLE001 - auditing must not stop the listener
                pass

    def _answer(self, conn: _Conn, status: int, body: dict | None, headers: dict[str, str] | None = None) -> None:
        payload = b"" if body is None else json.dumps(body, default=str).encode()
        lines = [f"HTTP/1.1 {status} {REASONS.get(status, '')}", "Connection: close",
                 f"Content-Length: {len(payload)}", "Cache-Control: no-store"]
        if body is not None:
            lines.append("Content-Type: application/json")
        lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
        out = ("\r\n".join(lines) + "\r\n\r\n").encode() + payload
        try:
            conn.sock.settimeout(SEND_TIMEOUT_S)
            conn.sock.sendall(out)
        except OSError:
            pass
        self._close(conn)


REASONS = {200: "OK", 204: "No Content", 400: "Bad Request", 401: "Unauthorized", 403: "Forbidden",
           404: "Not Found", 405: "Method Not Allowed", 413: "Content Too Large", 421: "Misdirected Request",
           431: "Request Header Fields Too Large", 503: "Service Unavailable"}


def parse_head(head: bytes) -> Request | None:
    try:
        text = head.decode("latin-1")
    except UnicodeDecodeError:
        return None
    lines = text.split("\r\n")
    parts = lines[0].split(" ")
    if len(parts) != 3 or not parts[2].startswith("HTTP/1."):
        return None
    headers: dict[str, str] = {}
    for line in lines[1:]:
        name, sep, value = line.partition(":")
        if not sep or not name or name != name.strip():
            return None
        headers[name.lower()] = value.strip()
    return Request(parts[0].upper(), parts[1], headers)


def _cookie(header: str, name: str) -> str | None:
    jar = SimpleCookie()
    try:
        jar.load(header)
    except CookieError:
        return None
    morsel = jar.get(name)
    return morsel.value if morsel is not None else None


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET
