"""The viser relay: viser runs its own, unauthenticated HTTP + websocket server, so it listens
on loopback on a private port and the public FastAPI process stands in front of it.

- `GET /` serves viser's single-file client (`viser/client/build/index.html`) to a logged-in
  browser; the client then opens a websocket to the page's own URL (`ws://host:port/`).
- `WS /` checks the session cookie (and that the Origin, when sent, is this host), then opens
  the upstream websocket to viser with the subprotocol the browser offered (`viser-v<version>`;
  viser refuses a mismatch) and pumps frames both ways until either side closes.
- `ViserSessions` remembers which login session each viser client id belongs to, so the
  dashboard can apply the control lease and write who did what into the audit log. The tie is an
  explicit handshake: the relay opens its upstream websocket at `/?ppam_claim=<nonce>`, a random
  nonce it registered for this login, and viser's connect callback reads the nonce from that
  connection's request and claims it (`bind`). Connections may open in any order and at once;
  one that carries no registered nonce (not through the relay, or given up on) gets no login.
  On a loaded machine the callback can take seconds: the relay waits for it (or for viser
  closing the connection) as long as a hang takes, never a host's scheduling delay.
"""

from __future__ import annotations

import asyncio
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import viser
import websockets
from fastapi import WebSocket, WebSocketDisconnect
from websockets.asyncio.client import connect as ws_connect
from websockets.protocol import State

from server.web.auth import Principal, same_origin, websocket_principal

VISER_INDEX = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
UPSTREAM_MAX_BYTES = 50 * 1024 * 1024  # as viser's own server: scene messages can be large
BIND_HANG_S = 60.0  # viser's connect callback this late: viser is hung, not slow
CLAIM_POLL_S = 0.05
WS_POLICY_VIOLATION = 1008
CLAIM_PARAM = "ppam_claim"


def viser_index_html() -> bytes:
    return VISER_INDEX.read_bytes()


@dataclass
class Claim:
    """One login's upstream connection, waiting for viser's connect callback."""

    who: Principal
    nonce: str = field(default_factory=lambda: secrets.token_urlsafe(18))
    claimed: threading.Event = field(default_factory=threading.Event)


def claim_nonce(request_path: str | None) -> str | None:
    """The nonce of an upstream websocket's request path (`/?ppam_claim=...`), if it carries one."""
    if not request_path:
        return None
    values = parse_qs(urlsplit(request_path).query).get(CLAIM_PARAM)
    return values[0] if values else None


class ViserSessions:
    """viser client id -> the Principal whose browser it is."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: dict[str, Claim] = {}
        self._by_client: dict[int, Principal] = {}

    def expect(self, who: Principal) -> Claim:
        claim = Claim(who)
        with self._lock:
            self._pending[claim.nonce] = claim
        return claim

    def cancel(self, claim: Claim) -> None:
        """Give up on a claim: a callback that still comes with its nonce gets no login."""
        with self._lock:
            self._pending.pop(claim.nonce, None)

    def bind(self, client_id: int, nonce: str | None) -> Principal | None:
        """Called from viser's connect callback with the nonce of the connection's request; None =
        the connection did not come through the relay (or came after the relay gave up on it)."""
        with self._lock:
            claim = self._pending.pop(nonce, None) if nonce else None
            if claim is None:
                return None
            self._by_client[client_id] = claim.who
        claim.claimed.set()
        return claim.who

    def principal_of(self, client_id: int) -> Principal | None:
        with self._lock:
            return self._by_client.get(client_id)

    def forget(self, client_id: int) -> None:
        with self._lock:
            self._by_client.pop(client_id, None)


async def claim_or_close(claimed: threading.Event, still_open: Callable[[], bool], hang_s: float = BIND_HANG_S) -> bool:
    """Wait until viser's connect callback claims the connection (True), or viser closes it or
    hangs (False)."""
    loop = asyncio.get_running_loop()
    give_up = loop.time() + hang_s
    while not claimed.is_set():
        if not still_open() or loop.time() > give_up:
            return claimed.is_set()
        await asyncio.sleep(CLAIM_POLL_S)
    return True


class ViserRelay:
    def __init__(self, viser_port: int, sessions: ViserSessions, host: str = "127.0.0.1"):
        self.upstream_url = f"ws://{host}:{viser_port}"
        self.sessions = sessions

    async def serve(self, ws: WebSocket) -> None:
        who = websocket_principal(ws)
        if who is None or not same_origin(ws):
            await ws.close(code=WS_POLICY_VIOLATION, reason="log in first")
            return
        offered = [p for p in ws.scope.get("subprotocols", []) if p.startswith("viser-v")]
        claim = self.sessions.expect(who)
        try:
            upstream = await ws_connect(
                f"{self.upstream_url}/?{CLAIM_PARAM}={claim.nonce}", subprotocols=offered or None,
                max_size=UPSTREAM_MAX_BYTES, compression=None, open_timeout=BIND_HANG_S,
            )
        except (OSError, websockets.InvalidHandshake, TimeoutError):
            self.sessions.cancel(claim)
            await ws.close(code=1011, reason="dashboard unavailable")
            return
        if not await claim_or_close(claim.claimed, lambda: upstream.state is State.OPEN):
            self.sessions.cancel(claim)  # viser closed it (e.g. a version mismatch: passed on below), or hangs
        await ws.accept(subprotocol=upstream.subprotocol)
        await self._pump(ws, upstream)

    @staticmethod
    async def _pump(ws: WebSocket, upstream: websockets.asyncio.client.ClientConnection) -> None:
        async def browser_to_viser() -> None:
            try:
                while True:
                    msg = await ws.receive()
                    if msg["type"] == "websocket.disconnect":
                        return
                    data = msg.get("bytes")
                    await upstream.send(data if data is not None else msg.get("text", ""))
            except (WebSocketDisconnect, websockets.ConnectionClosed):
                return

        async def viser_to_browser() -> None:
            try:
                async for data in upstream:
                    if isinstance(data, bytes):
                        await ws.send_bytes(data)
                    else:
                        await ws.send_text(data)
            except (WebSocketDisconnect, websockets.ConnectionClosed, RuntimeError):
                return

        tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        try:
            await ws.close()
        except (RuntimeError, WebSocketDisconnect):  # already closed by the browser
            pass
