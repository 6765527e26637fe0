"""MCAP export of one run (the `mcap` package), for Foxglove and PlotJuggler.

One channel per signal group, JSON messages with a JSON schema each, one message per controller
tick: `/angle` (desired, measured, velocity), `/pressures` (both muscles, desired and measured,
bar gauge), `/valves` (the 8 valve signals), `/p_s`, `/torques`. The run's events are
`foxglove.Log` messages on `/events`, in words. Log times are the run's start (its `created`
wall time) plus t_s; every message also carries `t_s`. The configuration (TOML) and the run's
metadata are MCAP metadata records.

The live stream of `ppam serve --foxglove-port` (server.web.foxglove_bridge) publishes the same
topics with the same schemas (`topic_schema`, `log_message`).
"""

from __future__ import annotations

import io
import json

import numpy as np
from mcap.writer import Writer

from server.runs.channels import BY_NAME, CHANNELS, GROUPS, VALVE_SIGNALS, channel_values
from server.runs.document import RunDocument
from server.runs.events import OTHER, TRIP, timeline, wall_seconds
from server.runs.export import config_toml

# one topic per channel group; the valves' topic carries the 8 signals as stored, not the counts
GROUP_FIELDS = {f"/{g}": VALVE_SIGNALS if g == "valves" else tuple(c.name for c in CHANNELS if c.group == g)
                for g in GROUPS}
LOG_SCHEMA = {  # foxglove.Log (https://docs.foxglove.dev/docs/visualization/message-schemas/log)
    "title": "foxglove.Log", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
        "line": {"type": "integer"},
    },
}
INFO, ERROR = 2, 4


def topic_schema(topic: str) -> dict:
    """The JSON schema of a GROUP_FIELDS topic: t_s and its fields, each with its unit."""
    props: dict = {"t_s": {"type": "number", "description": "time since the run's start (s)"}}
    for f in GROUP_FIELDS[topic]:
        if f in BY_NAME:
            ch = BY_NAME[f]
            props[f] = {"type": "number", "description": f"{ch.label} ({ch.unit})"}
        else:
            props[f] = {"type": "integer", "description": f"valve signal {f} (1 open, 0 closed)"}
    return {"title": f"ppam{topic.replace('/', '.')}", "type": "object", "properties": props}


def schema_data(schema: dict) -> bytes:
    """A schema as stored: the MCAP file and the live stream send these same bytes."""
    return json.dumps(schema).encode()


def log_message(ns: int, kind: str, category: str, text: str) -> dict:
    """A foxglove.Log message for an event (events.category and events.describe) at `ns`."""
    return {"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9}, "level": ERROR if category == TRIP else INFO,
            "message": text if category == OTHER else f"{category}: {text}", "name": kind, "file": "", "line": 0}


def _values(doc: RunDocument, field: str) -> np.ndarray:
    return doc.column(field) if field in VALVE_SIGNALS else channel_values(doc.rows, field)


def mcap_bytes(doc: RunDocument) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="ppam-lab")
    start_ns = int((wall_seconds(doc.created) or 0.0) * 1e9)
    t = doc.column("t_s")
    log_ns = start_ns + np.round(t * 1e9).astype(np.int64)
    for topic, fields in GROUP_FIELDS.items():
        schema = topic_schema(topic)
        schema_id = w.register_schema(schema["title"], "jsonschema", schema_data(schema))
        channel_id = w.register_channel(topic, "json", schema_id)
        cols = [t] + [_values(doc, f) for f in fields]
        fmt = "{" + ", ".join(f'"{name}": %s' for name in ("t_s", *fields)) + "}"
        as_int = [False] + [f in VALVE_SIGNALS for f in fields]
        table = np.column_stack(cols)
        for seq, (row, ns) in enumerate(zip(table.tolist(), log_ns.tolist(), strict=True)):
            text = fmt % tuple(str(int(v)) if i else repr(v) for v, i in zip(row, as_int, strict=True))
            w.add_message(channel_id, ns, text.encode(), ns, seq)
    log_schema = w.register_schema(LOG_SCHEMA["title"], "jsonschema", schema_data(LOG_SCHEMA))
    log_channel = w.register_channel("/events", "json", log_schema)
    for seq, e in enumerate(ev for ev in timeline(doc.events) if ev["t_s"] is not None):
        ns = start_ns + int(round(e["t_s"] * 1e9))
        msg = log_message(ns, e["kind"], e["category"], e["text"])
        w.add_message(log_channel, ns, json.dumps(msg).encode(), ns, seq)
    w.add_metadata("run", {k: str(v) for k, v in doc.metadata().items()})
    w.add_metadata("config", {"toml": config_toml(doc.config)})
    w.finish()
    return buf.getvalue()
