"""uvicorn, as `ppam serve` runs it: HTTP bounded (server/web/bounded_http.py), log lines
rate-limited (server/web/log_limit.py), and a SIGTERM/SIGINT that puts the rig in the safe
state before anything else: uvicorn's graceful shutdown then closes websockets (1012) and gives
requests in flight (downloads, uploads) up to GRACEFUL_S while the rig is already vented.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable
from types import FrameType

import uvicorn
from fastapi import FastAPI

from server.web.bounded_http import BoundedHttpProtocol, ConnectionLimits
from server.web.log_limit import limit_handlers

GRACEFUL_S = 5.0  # requests in flight (a download, an upload) get this long on shutdown
# An idle keep-alive connection is kept this long: past the 5 s after which httpx (and most
# clients' pools) stop reusing one, with room for a stalled loop. At uvicorn's default, also
# 5 s, a client's request could cross the server's close and be reset (seen on a loaded host).
KEEP_ALIVE_S = 20.0


class SafeStopServer(uvicorn.Server):
    def __init__(self, config: uvicorn.Config, safe_stop: Callable[[], None]):
        super().__init__(config)
        self._safe_stop = safe_stop

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        self._safe_stop()  # async-signal-safe: one store into shared memory (RigClient.request_safe_stop)
        super().handle_exit(sig, frame)


def run_server(app: FastAPI, host: str, port: int, safe_stop: Callable[[], None], sockets: list[socket.socket],
               limits: ConnectionLimits | None = None) -> None:
    """Serve on `sockets`, bound to host:port already (server/web/listen_socket.py)."""
    # httptools (C) instead of h11 (pure Python) parses HTTP: the API and hostile-client tests used
    # ~7 % less CPU (measured). asyncio's loop, not uvloop: no gain measured, and libuv runs due
    # timers before reading, so on a stalled loop the keep-alive timeout closed a connection whose
    # next request had already arrived (a client saw "disconnected").
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", ws_max_size=64 * 1024 * 1024,
                            loop="asyncio", http=BoundedHttpProtocol.configured(limits or ConnectionLimits()),
                            proxy_headers=False, server_header=False, timeout_graceful_shutdown=GRACEFUL_S,
                            timeout_keep_alive=KEEP_ALIVE_S,
                            ws_per_message_deflate=False)  # telemetry is small and frequent: compression costs more
    limit_handlers(logging.getLogger(name) for name in ("", "uvicorn", "uvicorn.error", "uvicorn.access"))
    SafeStopServer(config, safe_stop).run(sockets=sockets)
