"""`ppam serve --foxglove-port N`: the live telemetry over Foxglove's WebSocket protocol
(the foxglove-sdk package's server), to watch a run in Foxglove or PlotJuggler beside the dashboard.

Topics and JSON schemas are those of the MCAP download (server.runs.mcap_export): `/angle`,
`/pressures` (bar gauge), `/valves`, `/p_s`, `/torques`, one message per telemetry message (~50 Hz
during a run, 10 Hz between runs, with the fields that message has), and `/events`, a foxglove.Log
per status change of the rig (run started or ended, trip, e-stop, reset). Log times are this
process's wall clock when the message arrived; every message carries `t_s` too.

The bridge is one subscriber of the web process's telemetry hub, as a `/ws/telemetry` viewer is,
on a thread and event loop of its own: it never touches the rig process. The SDK's server sends
to each Foxglove client from its own tasks through a bounded backlog (BACKLOG_MESSAGES, behind
the socket's kernel buffer), dropping that client's oldest messages when it reads too slowly: a
slow client delays nobody else and holds a bounded amount of memory.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from typing import Any

import foxglove

from server.datadir import StartRefused
from server.runs.channels import VALVE_SIGNALS
from server.runs.events import category, describe
from server.runs.mcap_export import GROUP_FIELDS, LOG_SCHEMA, log_message, schema_data, topic_schema
from server.web.telemetry_hub import TelemetryHub

log = logging.getLogger("ppam.foxglove")
EVENTS_TOPIC = "/events"
BACKLOG_MESSAGES = 256  # per client, ~1 s of all topics at 50 Hz: the oldest go first beyond it
RESUBSCRIBE_S = 1.0  # after the hub refused (PPAM_MAX_VIEWERS reached) or dropped the bridge
STATUS_KEYS = ("kind", "state", "activity", "run_id", "event")  # what a status message's detail leaves out


def _json_channel(topic: str, schema: dict, context: foxglove.Context) -> foxglove.Channel:
    return foxglove.Channel(topic, message_encoding="json", context=context,
                            schema=foxglove.Schema(name=schema["title"], encoding="jsonschema",
                                                   data=schema_data(schema)))


def topic_payload(topic: str, msg: dict[str, Any]) -> dict[str, Any] | None:
    """A topic's message from one telemetry message: t_s and the topic's fields the message has
    (a number, finite), or None when it has none of them."""
    if topic == "/valves":
        signals = msg.get("signals")
        if not signals:
            return None
        values: dict[str, Any] = {name: int(v) for name, v in zip(VALVE_SIGNALS, signals, strict=True)}
    else:
        values = {f: float(msg[f]) for f in GROUP_FIELDS[topic]
                  if isinstance(msg.get(f), int | float) and math.isfinite(msg[f])}
    if not values or not isinstance(msg.get("t_s"), int | float):
        return None
    return {"t_s": float(msg["t_s"]), **values}


def status_log(msg: dict[str, Any], ns: int) -> dict[str, Any]:
    """The foxglove.Log of a status message, in the words of a run's events (server.runs.events)."""
    event = str(msg.get("event") or "status")
    detail = {k: v for k, v in msg.items() if k not in STATUS_KEYS}
    text = describe(event, detail)
    if msg.get("run_id") is not None:
        text = f"run {msg['run_id']}: {text}"
    return log_message(ns, event, category(event, detail), text)


class FoxgloveBridge:
    """The SDK's WebSocket server on `host:port` and the thread that feeds it from the hub."""

    def __init__(self, hub: TelemetryHub, host: str, port: int):
        self._hub = hub
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="PPAM Lab", host=host, port=port, context=self._context,
                                                 message_backlog_size=BACKLOG_MESSAGES)
        except RuntimeError as exc:  # the SDK's FoxgloveError: the port is taken, the address is not ours
            raise StartRefused(f"--foxglove-port {port} on {host}: {exc}") from None
        self.host = host
        self.port = self._server.port
        self._channels = {topic: _json_channel(topic, topic_schema(topic), self._context) for topic in GROUP_FIELDS}
        self._events = _json_channel(EVENTS_TOPIC, LOG_SCHEMA, self._context)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping: asyncio.Event | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ppam-foxglove", daemon=True)
        self._thread.start()
        self._ready.wait(5.0)

    @property
    def url(self) -> str:
        shown = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"ws://[{shown}]:{self.port}" if ":" in shown else f"ws://{shown}:{self.port}"

    def publish(self, msg: dict[str, Any]) -> None:
        """One hub message to the subscribed Foxglove clients (nothing is encoded for a topic none
        of them subscribed)."""
        ns = time.time_ns()
        kind = msg.get("kind")
        if kind == "telemetry":
            for topic, channel in self._channels.items():
                payload = topic_payload(topic, msg) if channel.has_sinks() else None
                if payload is not None:
                    channel.log(json.dumps(payload).encode(), log_time=ns)
        elif kind == "status" and self._events.has_sinks():
            self._events.log(json.dumps(status_log(msg, ns)).encode(), log_time=ns)

    def close(self) -> None:
        if self._loop is not None and self._stopping is not None:
            try:
                self._loop.call_soon_threadsafe(self._stopping.set)
            except RuntimeError:  # its loop has ended already
                pass
        self._thread.join(5.0)
        self._server.stop()

    # -- the bridge's thread ---------------------------------------------------------------------
    def _run(self) -> None:
        asyncio.run(self._serve())

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stopping = asyncio.Event()
        self._ready.set()
        refused = False
        while not self._stopping.is_set():
            sub = self._hub.subscribe()
            if sub is None:
                if not refused:
                    log.warning("telemetry viewers at PPAM_MAX_VIEWERS: the Foxglove bridge waits for a place")
                refused = True
            else:
                refused = False
                try:
                    await self._forward(sub.queue, sub.behind)
                finally:
                    self._hub.unsubscribe(sub)
            if not self._stopping.is_set():
                await _wait(self._stopping, RESUBSCRIBE_S)

    async def _forward(self, queue: asyncio.Queue, behind: asyncio.Event) -> None:
        """Until the bridge stops, or falls behind its queue (the hub stops feeding it then)."""
        assert self._stopping is not None
        ended = {asyncio.create_task(self._stopping.wait()), asyncio.create_task(behind.wait())}
        try:
            while True:
                get = asyncio.create_task(queue.get())
                done, _ = await asyncio.wait({get, *ended}, return_when=asyncio.FIRST_COMPLETED)
                if get not in done:
                    get.cancel()
                    if behind.is_set():
                        log.warning("the Foxglove bridge fell behind the telemetry: subscribing again")
                    return
                try:
                    self.publish(get.result())
                except Exception:  # noqa: BLE001 - one bad message must not end the stream
                    log.exception("Foxglove bridge: a message was not published")
        finally:
            for task in ended:
                task.cancel()


async def _wait(event: asyncio.Event, timeout_s: float) -> None:
    try:
        await asyncio.wait_for(event.wait(), timeout_s)
    except TimeoutError:
        pass
