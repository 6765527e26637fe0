"""The web process's HTTP connections, bounded: what one client (or all of them) can hold of it.

uvicorn's HTTP protocol (httptools) has no cap on connections, no deadline on a request head that
never completes, and no limit on its size: 20 000 idle sockets exhaust the process's descriptors
(and asyncio then logs a traceback per failed accept), and 20 headers of 50 MB take a gigabyte.
`BoundedHttpProtocol` is uvicorn's protocol class with, per connection:

- at most `max_connections` open connections, `max_per_client` from one address: one more is
  closed at once (before a byte is read), so descriptors never run out;
- the request head within `head_timeout_s` of its first byte (or of the connection), else closed;
- a head of at most `max_head_bytes` and `max_headers` fields, else 431 and closed.

Idle keep-alive connections are closed by uvicorn's own `timeout_keep_alive`. A connection
upgraded to a websocket leaves these counts (the telemetry hub caps its viewers).
"""

from __future__ import annotations

import asyncio
from collections import Counter
from dataclasses import dataclass
from typing import Any, ClassVar

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol


@dataclass(frozen=True)
class ConnectionLimits:
    max_connections: int = 1024
    max_per_client: int = 256
    head_timeout_s: float = 10.0
    max_head_bytes: int = 64 * 1024
    max_headers: int = 100


class BoundedHttpProtocol(HttpToolsProtocol):
    limits: ClassVar[ConnectionLimits] = ConnectionLimits()
    _per_client: ClassVar[Counter[str]] = Counter()
    _open: ClassVar[int] = 0
    refused: ClassVar[int] = 0  # connections closed at once: over a cap, a head too slow or too large

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._counted: str | None = None
        self._head_bytes = 0
        self._tail = b""  # the last bytes of the previous chunk: a head's end can straddle two
        self._header_count = 0
        self._in_head = True
        self._head_timer: asyncio.TimerHandle | None = None

    @classmethod
    def configured(cls, limits: ConnectionLimits) -> type[BoundedHttpProtocol]:
        """A subclass with these limits and counts of its own (one per server)."""
        return type("BoundedHttpProtocol", (cls,), {"limits": limits, "_per_client": Counter(), "_open": 0,
                                                    "refused": 0})

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        cls = type(self)
        client = self.client[0] if self.client else "?"
        if cls._open >= self.limits.max_connections or cls._per_client[client] >= self.limits.max_per_client:
            cls.refused += 1
            transport.abort()
            return
        cls._open += 1
        cls._per_client[client] += 1
        self._counted = client
        self._arm_head_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._release()
        super().connection_lost(exc)

    def _release(self) -> None:
        self._cancel_head_timer()
        if self._counted is not None:
            cls = type(self)
            cls._open -= 1
            cls._per_client[self._counted] -= 1
            if cls._per_client[self._counted] <= 0:
                del cls._per_client[self._counted]
            self._counted = None

    def handle_websocket_upgrade(self) -> None:
        self._release()
        super().handle_websocket_upgrade()

    def data_received(self, data: bytes) -> None:
        if self.transport.is_closing():
            return
        if self._in_head:  # count the head's bytes only: a body that follows it in the chunk is not
            end = (self._tail + data).find(b"\r\n\r\n")
            self._head_bytes += len(data) if end < 0 else max(0, end + 4 - len(self._tail))
            self._tail = data[-3:]
            if self._head_bytes > self.limits.max_head_bytes:
                self._refuse_head(f"request head over {self.limits.max_head_bytes} bytes")
                return
        super().data_received(data)

    # httptools callbacks
    def on_message_begin(self) -> None:
        super().on_message_begin()
        if not self._in_head:  # the next request on a kept-alive connection
            self._in_head, self._head_bytes, self._header_count, self._tail = True, 0, 0, b""
            self._arm_head_timer()

    def on_header(self, name: bytes, value: bytes) -> None:
        if self.transport.is_closing():
            return
        self._header_count += 1
        if self._header_count > self.limits.max_headers:
            self._refuse_head(f"more than {self.limits.max_headers} header fields")
            return
        super().on_header(name, value)

    def on_headers_complete(self) -> None:
        self._in_head = False
        self._cancel_head_timer()
        if not self.transport.is_closing():  # refused while the parser was still in this head
            super().on_headers_complete()

    def on_body(self, body: bytes) -> None:
        if self.cycle is not None:
            super().on_body(body)

    def on_message_complete(self) -> None:
        if self.cycle is not None:
            super().on_message_complete()

    # --
    def _arm_head_timer(self) -> None:
        self._cancel_head_timer()
        self._head_timer = self.loop.call_later(self.limits.head_timeout_s, self._head_too_slow)

    def _cancel_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_too_slow(self) -> None:
        self._head_timer = None
        if self._in_head and not self.transport.is_closing():
            type(self).refused += 1
            self.transport.close()

    def _refuse_head(self, why: str) -> None:
        if self.transport.is_closing():
            return
        type(self).refused += 1
        body = why.encode()
        self.transport.write(b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-type: text/plain\r\n"
                             b"connection: close\r\ncontent-length: " + str(len(body)).encode() + b"\r\n\r\n" + body)
        self.transport.close()
