"""The viser relay: viser runs its own, unauthenticated HTTP + websocket server, so it listens
on loopback on a private port and the public FastAPI process stands in front of it.

- `GET /` serves viser's single-file client (`viser/client/build/index.html`) to a logged-in
  browser; the client then opens a websocket to the page's own URL (`ws://host:port/`).
- `WS /` checks the session cookie (and that the Origin, when sent, is this host), then opens
  the upstream websocket to viser with the subprotocol the browser offered (`viser-v<version>`;
  viser refuses a mismatch) and pumps frames both ways until either side closes.
- `ViserSessions` remembers which login session each viser client id belongs to, so the
  dashboard can apply the control lease and write who did what into the audit log. viser
  numbers clients in connection order and does not expose the handshake, so the relay opens
  upstream connections one at a time and waits for viser's connect callback to claim it. On a
  loaded machine that callback can take seconds: the relay waits for it (or for viser closing
  the connection) as long as a hang takes, never a host's scheduling delay, and a claim given up
  on stays in the queue as a placeholder, so that a late callback takes the placeholder, not the
  next browser's login.
"""

from __future__ import annotations

import asyncio
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path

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


def viser_index_html() -> bytes:
    return VISER_INDEX.read_bytes()


class ViserSessions:
    """viser client id -> the Principal whose browser it is."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: deque[tuple[Principal | None, threading.Event, list[int]]] = deque()
        self._by_client: dict[int, Principal] = {}

    def expect(self, who: Principal) -> tuple[threading.Event, list[int]]:
        claimed, slot = threading.Event(), []
        with self._lock:
            self._pending.append((who, claimed, slot))
        return claimed, slot

    def cancel(self, claimed: threading.Event, callback_may_follow: bool) -> None:
        """Give up on a claim. `callback_may_follow`: viser accepted the connection, so its connect
        callback can still come: the claim stays in the queue as a placeholder (no principal) for
        it to take, and the callbacks behind it stay matched to their own logins."""
        with self._lock:
            if callback_may_follow:
                self._pending = deque((None, c, sl) if c is claimed else (w, c, sl) for w, c, sl in self._pending)
            else:
                self._pending = deque(p for p in self._pending if p[1] is not claimed)

    def bind(self, client_id: int) -> Principal | None:
        """Called from viser's on_client_connect; None = the connection did not come through the
        relay (or came so late that the relay gave up on it)."""
        with self._lock:
            if not self._pending:
                return None
            who, claimed, slot = self._pending.popleft()
            if who is None:
                return None
            self._by_client[client_id] = who
        slot.append(client_id)
        claimed.set()
        return who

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
        self._connect_lock = asyncio.Lock()

    async def serve(self, ws: WebSocket) -> None:
        who = websocket_principal(ws)
        if who is None or not same_origin(ws):
            await ws.close(code=WS_POLICY_VIOLATION, reason="log in first")
            return
        offered = [p for p in ws.scope.get("subprotocols", []) if p.startswith("viser-v")]
        async with self._connect_lock:
            claimed, _ = self.sessions.expect(who)
            try:
                upstream = await ws_connect(
                    self.upstream_url, subprotocols=offered or None, max_size=UPSTREAM_MAX_BYTES,
                    compression=None, open_timeout=BIND_HANG_S,
                )
            except (OSError, websockets.InvalidHandshake, TimeoutError):
                self.sessions.cancel(claimed, callback_may_follow=False)
                await ws.close(code=1011, reason="dashboard unavailable")
                return
            if not await claim_or_close(claimed, lambda: upstream.state is State.OPEN):
                # viser closed it (e.g. a version mismatch: passed on below), or hangs
                self.sessions.cancel(claimed, callback_may_follow=upstream.state is State.OPEN)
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
