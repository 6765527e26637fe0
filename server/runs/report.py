"""The energy report of one run as JSON: everything the PDF (server.runs.report_pdf) states,
machine-readable, with one strict encoder for both downloads.

Nothing is computed here beyond unit changes: the numbers come from the run's summary
(ppam_core's energy accounting).
"""

from __future__ import annotations

import json
import math
from typing import Any

from server.runs.document import RunDocument
from server.runs.events import outcome, timeline
from server.runs.export import gain_schedule


def report_json(doc: RunDocument) -> dict[str, Any]:
    """Everything the PDF states, machine-readable."""
    return {
        "run": {**doc.metadata(), "outcome": outcome(doc.status, doc.stop, doc.events)},
        "software": doc.versions,
        "summary": doc.summary,
        "loop": doc.loop,
        "gains": gains_timeline(doc),
        "events": doc.events,
        "events_in_words": timeline(doc.events),
        "config": doc.config.model_dump(exclude_none=True),
        # a run stored by an older version: its configuration as stored, and the keys today's
        # schema refused (each replaced by today's default in "config")
        "config_stored": doc.config_stored,
        "config_problems": doc.config_problems,
    }


def report_json_text(doc: RunDocument) -> str:
    """report.json, the one encoder of both downloads: strict JSON (a NaN, e.g. a velocity the card
    does not measure, is written as null, never as the non-standard NaN)."""
    return json.dumps(_finite(report_json(doc)), indent=2, default=float, allow_nan=False)


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def gains_timeline(doc: RunDocument) -> list[dict[str, Any]]:
    """The PID gains the run started with, then every change during it (export.gain_schedule)."""
    return [{"t_s": t, "kp": kp, "kd": kd, "ki": ki, "source": "configuration" if i == 0 else "changed"}
            for i, (t, kp, kd, ki) in enumerate(gain_schedule(doc.config, doc.events).tolist())]
