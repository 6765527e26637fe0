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
  upstream connections one at a time and waits for viser's connect callback to claim it.
"""

from __future__ import annotations

import asyncio
import threading
from collections import deque
from pathlib import Path

import viser
import websockets
from fastapi import WebSocket, WebSocketDisconnect
from websockets.asyncio.client import connect as ws_connect

from server.web.auth import Principal, same_origin, websocket_principal

VISER_INDEX = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
UPSTREAM_MAX_BYTES = 50 * 1024 * 1024  # as viser's own server: scene messages can be large
BIND_TIMEOUT_S = 3.0
WS_POLICY_VIOLATION = 1008


def viser_index_html() -> bytes:
    return VISER_INDEX.read_bytes()


class ViserSessions:
    """viser client id -> the Principal whose browser it is."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: deque[tuple[Principal, threading.Event, list[int]]] = deque()
        self._by_client: dict[int, Principal] = {}

    def expect(self, who: Principal) -> tuple[threading.Event, list[int]]:
        claimed, slot = threading.Event(), []
        with self._lock:
            self._pending.append((who, claimed, slot))
        return claimed, slot

    def cancel(self, claimed: threading.Event) -> None:
        with self._lock:
            self._pending = deque(p for p in self._pending if p[1] is not claimed)

    def bind(self, client_id: int) -> Principal | None:
        """Called from viser's on_client_connect; None = the connection did not come through the relay."""
        with self._lock:
            if not self._pending:
                return None
            who, claimed, slot = self._pending.popleft()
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
                    compression=None, open_timeout=BIND_TIMEOUT_S,
                )
            except (OSError, websockets.InvalidHandshake, TimeoutError):
                self.sessions.cancel(claimed)
                await ws.close(code=1011, reason="dashboard unavailable")
                return
            if not await asyncio.to_thread(claimed.wait, BIND_TIMEOUT_S):
                # viser refused it (e.g. version mismatch); pass its close on below
                self.sessions.cancel(claimed)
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
