"""`ppam serve --foxglove-port`: the live telemetry over Foxglove's WebSocket protocol, on the
topics and with the schemas of the MCAP download, read by a protocol client (the `websockets`
package speaking the protocol: advertise, subscribe, binary message-data frames)."""

from __future__ import annotations

import asyncio
import io
import json
import os
import re
import socket
import struct
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
import websockets
from mcap.reader import make_reader
from serve_process import AUTH, Served, fresh_service, start_serve, stop_serve

from server.datadir import StartRefused
from server.runs.mcap_export import GROUP_FIELDS
from server.web.foxglove_bridge import FoxgloveBridge, status_log, topic_payload
from server.web.telemetry_hub import TelemetryHub

# Foxglove's WebSocket protocol under the subprotocol name foxglove-sdk servers accept (the same
# messages as the older name foxglove.websocket.v1)
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # binary opcode: subscription id (uint32 LE), log time (uint64 LE ns), payload
TOPICS = {*GROUP_FIELDS, "/events"}
RUN = {"run": {"duration_s": 3.0}, "energy": {"start_s": 1.0}}
N_MESSAGES = 1000


@dataclass
class FoxgloveClient:
    """A minimal client of the protocol: the advertised channels, subscriptions, message data."""

    ws: websockets.ClientConnection
    channels: dict[str, dict] = field(default_factory=dict)  # by topic, as advertised
    by_subscription: dict[int, str] = field(default_factory=dict)
    messages: list[tuple[str, int, dict]] = field(default_factory=list)  # topic, log time ns, payload

    @classmethod
    async def connect(cls, url: str) -> FoxgloveClient:
        client = cls(await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=2**22))
        assert client.ws.subprotocol == SUBPROTOCOL
        while not TOPICS <= set(client.channels):
            client._control(await asyncio.wait_for(client.ws.recv(), 10.0))
        return client

    def _control(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "advertise":
                self.channels.update({ch["topic"]: ch for ch in op["channels"]})
            return
        opcode, sub_id, log_ns = struct.unpack_from("<BIQ", frame)
        if opcode == MESSAGE_DATA:
            self.messages.append((self.by_subscription[sub_id], log_ns, json.loads(frame[13:])))

    async def subscribe(self, topics: set[str]) -> None:
        subs = [{"id": i, "channelId": self.channels[t]["id"]} for i, t in enumerate(sorted(topics), start=1)]
        self.by_subscription.update({s["id"]: t for s, t in zip(subs, sorted(topics), strict=True)})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    async def read_until(self, done: asyncio.Event) -> None:
        while not done.is_set():
            try:
                self._control(await asyncio.wait_for(self.ws.recv(), 0.5))
            except TimeoutError:
                continue

    def on(self, topic: str) -> list[dict]:
        return [m for t, _, m in self.messages if t == topic]


def _recv_exactly(s: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        part = s.recv(n - len(data))
        assert part, "the server closed the connection"
        data += part
    return data


def _text_frame(s: socket.socket) -> str:
    """One unfragmented frame from the server (unmasked, RFC 6455 5.2), as text."""
    _, length = _recv_exactly(s, 2)
    if length == 126:
        (length,) = struct.unpack(">H", _recv_exactly(s, 2))
    elif length == 127:
        (length,) = struct.unpack(">Q", _recv_exactly(s, 8))
    return _recv_exactly(s, length).decode()


def stalled_client(port: int) -> socket.socket:
    """A client that completes the handshake, subscribes to every advertised channel and then never
    reads, with the smallest receive buffer the kernel allows."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)  # before connecting: the window it advertises
    s.connect(("127.0.0.1", port))
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    advertised: list[dict] = []
    while len(advertised) < len(TOPICS):  # serverInfo, then the channels
        op = json.loads(_text_frame(s))
        advertised += op.get("channels", []) if op["op"] == "advertise" else []
    subs = [{"id": i, "channelId": ch["id"]} for i, ch in enumerate(advertised, start=1)]
    payload = json.dumps({"op": "subscribe", "subscriptions": subs}).encode()
    mask = b"\x01\x02\x03\x04"  # client frames are masked (RFC 6455 5.3)
    s.sendall(bytes([0x81, 0x80 | 126]) + struct.pack(">H", len(payload)) + mask
              + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
    return s


# -- the messages ------------------------------------------------------------------------------------
RUN_MESSAGE = {"kind": "telemetry", "run_id": 4, "tick": 50, "t_s": 0.1, "theta_deg": 1.5, "theta_des_deg": 2.0,
               "p1_bar": 1.2, "p2_bar": 0.8, "p1_des_bar": 1.3, "p2_des_bar": 0.7, "ps_nm": 14.0,
               "torque_des_nm": 0.5, "torque_nm": 0.4, "signals": [1, 0, 0, 0, 0, 0, 1, 0], "tripped": False}
IDLE_MESSAGE = {"kind": "telemetry", "run_id": None, "tick": None, "t_s": 12.0, "theta_deg": -0.5,
                "p1_bar": 0.01, "p2_bar": float("nan"), "signals": [0] * 8, "tripped": False, "state": "idle"}


def test_a_run_message_fills_every_topic_with_its_fields() -> None:
    assert topic_payload("/angle", RUN_MESSAGE) == {"t_s": 0.1, "theta_des_deg": 2.0, "theta_deg": 1.5}
    assert topic_payload("/pressures", RUN_MESSAGE) == {"t_s": 0.1, "p1_des_bar": 1.3, "p1_bar": 1.2,
                                                        "p2_des_bar": 0.7, "p2_bar": 0.8}
    valves = topic_payload("/valves", RUN_MESSAGE)
    assert valves is not None and list(valves)[1:] == list(GROUP_FIELDS["/valves"])
    assert list(valves.values())[1:] == RUN_MESSAGE["signals"]
    assert topic_payload("/torques", RUN_MESSAGE) == {"t_s": 0.1, "torque_des_nm": 0.5, "torque_nm": 0.4}


def test_an_idle_message_sends_only_what_it_measured_and_never_nan() -> None:
    assert topic_payload("/angle", IDLE_MESSAGE) == {"t_s": 12.0, "theta_deg": -0.5}
    assert topic_payload("/pressures", IDLE_MESSAGE) == {"t_s": 12.0, "p1_bar": 0.01}
    assert topic_payload("/p_s", IDLE_MESSAGE) is None and topic_payload("/torques", IDLE_MESSAGE) is None


def test_a_status_change_is_a_log_in_words_and_a_trip_is_an_error() -> None:
    started = status_log({"kind": "status", "state": "running", "run_id": 4, "event": "started"}, 5 * 10**9 + 7)
    assert started["message"] == "run 4: started" and started["level"] == 2
    assert started["timestamp"] == {"sec": 5, "nsec": 7} and started["name"] == "started"
    trip = status_log({"kind": "status", "state": "tripped", "run_id": 4, "event": "trip", "reason": "watchdog"}, 0)
    assert trip["level"] == 4 and "interlock trip: watchdog" in trip["message"]


def test_a_port_in_use_is_refused_in_words() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        with pytest.raises(StartRefused, match=f"--foxglove-port {taken.getsockname()[1]}"):
            FoxgloveBridge(TelemetryHub(), "127.0.0.1", taken.getsockname()[1])


def test_the_bridge_forwards_the_hub_to_a_client_while_another_never_reads() -> None:
    hub = TelemetryHub()
    bridge = FoxgloveBridge(hub, "127.0.0.1", 0)
    stalled = None
    try:
        async def scenario() -> FoxgloveClient:
            client = await FoxgloveClient.connect(bridge.url)
            await client.subscribe({"/angle", "/events"})
            nonlocal stalled
            stalled = await asyncio.to_thread(stalled_client, bridge.port)
            done = asyncio.Event()
            reader = asyncio.create_task(client.read_until(done))
            while not client.on("/angle"):  # the bridge is subscribed to the hub, the client to the bridge
                hub.publish({**RUN_MESSAGE, "t_s": -1.0})
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.2)
            client.messages.clear()
            for tick in range(N_MESSAGES):
                hub.publish({**RUN_MESSAGE, "tick": tick, "t_s": tick * 0.02, "theta_deg": float(tick)})
                if tick % 20 == 0:
                    await asyncio.sleep(0.05)  # ~8 times the rate of a run: the bridge's thread forwards as it goes
            hub.publish({"kind": "status", "state": "idle", "run_id": 4, "event": "run_ended"})
            while len(client.on("/events")) == 0:
                await asyncio.sleep(0.05)
            done.set()
            await reader
            await client.ws.close()
            return client

        client = asyncio.run(asyncio.wait_for(scenario(), 120.0))
        angles = [m["theta_deg"] for m in client.on("/angle")]
        assert angles == [float(t) for t in range(N_MESSAGES)]  # every one, in order, the stalled client beside it
        assert client.on("/events")[0]["message"] == "run 4: run ended"
        assert hub.viewers_dropped == 0  # the bridge kept up with the hub
    finally:
        if stalled is not None:
            stalled.close()
        bridge.close()
    assert hub.subscriber_count() == 0


# -- a real `ppam serve --foxglove-port` -----------------------------------------------------------------
PPAM = Path(sys.executable).with_name("ppam")


def _ppam_serve(*args: str, tmp_path: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PPAM_TOKEN"}
    return subprocess.run([str(PPAM), "serve", "--data", str(tmp_path / "data"), *args], env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.processes
def test_serve_help_lists_the_foxglove_port_off_by_default(tmp_path: Path) -> None:
    out = _ppam_serve("--help", tmp_path=tmp_path).stdout
    assert "--foxglove-port N" in out and "default: off" in " ".join(out.split())


@pytest.mark.processes
def test_a_bad_foxglove_port_and_a_public_host_without_a_token_are_refused(tmp_path: Path) -> None:
    bad = _ppam_serve("--foxglove-port", "70000", tmp_path=tmp_path)
    assert bad.returncode == 2 and "--foxglove-port" in bad.stderr and "0-65535" in bad.stderr
    public = _ppam_serve("--host", "0.0.0.0", "--foxglove-port", "0", tmp_path=tmp_path)
    assert public.returncode == 2 and "PPAM_TOKEN" in public.stderr, public.stderr


@pytest.fixture(scope="module")
def foxglove_served(tmp_path_factory: pytest.TempPathFactory) -> tuple[Served, str]:
    s = start_serve(tmp_path_factory.mktemp("foxglove") / "data", args=("--foxglove-port", "0"))
    try:
        found = re.search(r"Live telemetry for Foxglove / PlotJuggler.*: (ws://127\.0\.0\.1:\d+)", s.log())
        assert found, s.log()
        yield s, found.group(1)
    finally:
        stop_serve(s)


def _mcap(content: bytes) -> tuple[dict[str, tuple[str, str]], dict[str, dict[float, dict]]]:
    """Schemas (name, text) and messages by t_s, each by topic."""
    reader = make_reader(io.BytesIO(content))
    summary = reader.get_summary()
    schemas = {ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].data.decode())
               for ch in summary.channels.values()}
    by_t: dict[str, dict[float, dict]] = {}
    for _, channel, message in reader.iter_messages():
        body = json.loads(message.data)
        if "t_s" in body:
            by_t.setdefault(channel.topic, {})[body["t_s"]] = body
    return schemas, by_t


@pytest.mark.processes
def test_a_foxglove_client_watches_a_run_on_the_topics_and_schemas_of_its_mcap(foxglove_served) -> None:
    served, url = foxglove_served
    port = int(url.rsplit(":", 1)[1])

    async def scenario() -> tuple[FoxgloveClient, int]:
        client = await FoxgloveClient.connect(url)
        await client.subscribe(TOPICS)
        stalled = await asyncio.to_thread(stalled_client, port)
        done = asyncio.Event()
        reader = asyncio.create_task(client.read_until(done))
        try:
            async with httpx.AsyncClient(base_url=served.url, headers=AUTH, timeout=30.0) as op:
                await asyncio.to_thread(_fresh, served)
                run_id = (await op.post("/api/runs", json=RUN)).json()["id"]
                while (await op.get(f"/api/runs/{run_id}")).json()["status"] in ("queued", "running"):
                    await asyncio.sleep(0.2)
            await asyncio.sleep(0.5)  # the run's last messages are on their way
        finally:
            done.set()
            await reader
            stalled.close()
            await client.ws.close()
        return client, run_id

    client, run_id = asyncio.run(asyncio.wait_for(scenario(), 180.0))
    with httpx.Client(base_url=served.url, timeout=60.0) as api:
        run = api.get(f"/api/runs/{run_id}").json()
        mcap = api.get(f"/api/runs/{run_id}/data.mcap")
        health = api.get("/api/health").json()
    assert run["status"] == "done", run
    assert health["foxglove_url"] == url
    schemas, stored = _mcap(mcap.content)

    # the same topics with the same schemas as the run's MCAP download
    assert set(client.channels) == TOPICS == set(schemas)
    for topic, ch in client.channels.items():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert (ch["schemaName"], ch["schema"]) == schemas[topic], topic

    # the run as it went: its messages (those with a desired angle) in order, each equal to the
    # stored tick of the same run time
    live = [m for m in client.on("/angle") if "theta_des_deg" in m]
    t = [m["t_s"] for m in live]
    assert len(live) >= 30 and t == sorted(set(t)), t
    assert t[0] < 1.0 and t[-1] > RUN["run"]["duration_s"] - 1.0  # from its first second to its last
    run_times = set(t)
    for topic in GROUP_FIELDS:
        for m in client.on(topic):
            if m["t_s"] in run_times:
                tick = stored[topic][m["t_s"]]
                assert {k: tick[k] for k in m} == pytest.approx(m, rel=1e-9), topic
    assert any(m["message"] == f"run {run_id}: started" for m in client.on("/events")), client.on("/events")
    print(f"FIGURE foxglove: {len(live)} live /angle messages of a {RUN['run']['duration_s']:g} s run "
          f"(t_s {t[0]:.3f}-{t[-1]:.3f} s), {len(client.messages)} messages on {len(TOPICS)} topics, "
          f"a stalled client beside it")


def _fresh(served: Served) -> None:
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as c:
        fresh_service(c)
