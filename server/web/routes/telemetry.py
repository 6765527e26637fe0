"""/ws/telemetry: the controller's decimated telemetry, read-only, to logged-in viewers."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections import OrderedDict

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.web.auth import same_origin, websocket_principal
from server.web.deps import Lab

log = logging.getLogger("ppam.web")
WS_POLICY_VIOLATION = 1008  # no or wrong credentials, other Origin (sent before accept: HTTP 403)
WS_TRY_AGAIN_LATER = 1013  # PPAM_MAX_VIEWERS reached
WS_TOO_SLOW = 4000  # the viewer fell behind its bounded queue and was dropped
CLOSE_TIMEOUT_S = 2.0  # a viewer that does not read may not read our close frame either


class _EncodedOnce:
    """Every viewer gets the same message object from the hub: serialise it once, not once per
    viewer (50 viewers at 50 Hz would otherwise be 2500 json.dumps a second in the web process)."""

    def __init__(self, size: int = 512):
        self._cache: OrderedDict[int, tuple[dict, str]] = OrderedDict()
        self._size = size

    def __call__(self, msg: dict) -> str:
        hit = self._cache.get(id(msg))
        if hit is not None and hit[0] is msg:  # the entry keeps msg alive, so its id is not reused
            return hit[1]
        text = json.dumps(msg)
        self._cache[id(msg)] = (msg, text)
        if len(self._cache) > self._size:
            self._cache.popitem(last=False)
        return text


def telemetry_router() -> APIRouter:
    router = APIRouter()
    encode = _EncodedOnce()  # used from the event loop's thread only

    @router.websocket("/ws/telemetry")
    async def telemetry(ws: WebSocket, svc: Lab) -> None:
        """Read-only stream of the controller's decimated telemetry, one JSON object per message.
        Needs the session cookie or the bearer token and, from a browser, this Origin; at most
        PPAM_MAX_VIEWERS at once; a viewer that falls behind is dropped (close code 4000)."""
        if websocket_principal(ws) is None or not same_origin(ws):
            await ws.close(code=WS_POLICY_VIOLATION, reason="log in first")  # refused before accept
            return
        sub = svc.hub.subscribe()
        await ws.accept()
        if sub is None:
            await ws.close(code=WS_TRY_AGAIN_LATER,
                           reason=f"too many telemetry viewers ({svc.hub.max_viewers}, PPAM_MAX_VIEWERS)")
            return
        pump = asyncio.create_task(_pump_telemetry(ws, sub.queue, svc.hub.latest_status, encode))
        behind = asyncio.create_task(sub.behind.wait())
        try:
            done, _ = await asyncio.wait({pump, behind}, return_when=asyncio.FIRST_COMPLETED)
            if behind in done:
                pump.cancel()
                client = f"{ws.client.host}:{ws.client.port}" if ws.client else "?"
                log.warning("telemetry viewer %s dropped: %d messages behind", client, sub.queue.qsize())
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(ws.close(code=WS_TOO_SLOW, reason="too slow: fell behind"),
                                           CLOSE_TIMEOUT_S)
        finally:
            for task in (pump, behind):
                task.cancel()
            await asyncio.gather(pump, behind, return_exceptions=True)
            svc.hub.unsubscribe(sub)

    return router


async def _pump_telemetry(ws: WebSocket, queue: asyncio.Queue, first: dict | None, encode: _EncodedOnce) -> None:
    try:
        if first is not None:
            await ws.send_text(encode(first))
        while True:
            await ws.send_text(encode(await queue.get()))
    except (WebSocketDisconnect, RuntimeError, OSError):
        return  # the viewer went away: the endpoint unsubscribes it
