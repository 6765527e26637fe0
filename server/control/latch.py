"""The interlock's latch, kept in the data directory (`DIR/latch.json`) so that it survives the
process: written (atomically, fsync'ed) the moment the interlock latches, removed when an
operator resets it. Every rig service that starts on the directory reads it and starts tripped
with the stored cause. A deliberate shutdown of the service is not stored: it is no fault.

File: {"reason", "detail", "wall_time_s", "pid", "run_id"}. A file that cannot be read is
taken as a latch too (reason "latch_unreadable"): the safe side.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from hardware.interlock import TripRecord
from server.datadir import atomic_write_text, remove_durably

LATCH_FILE = "latch.json"
NOT_STORED = ("shutdown",)  # the service was stopped on purpose: nothing for the next one to clear


def latch_path(data_dir: Path) -> Path:
    return Path(data_dir) / LATCH_FILE


def save_latch(data_dir: Path, rec: TripRecord, run_id: int | None) -> None:
    doc = {"reason": rec.reason, "detail": rec.detail, "wall_time_s": rec.wall_time_s, "pid": os.getpid(),
           "run_id": run_id}
    atomic_write_text(latch_path(data_dir), json.dumps(doc, default=str, indent=1) + "\n")


def load_latch(data_dir: Path) -> dict | None:
    path = latch_path(data_dir)
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
        return {"reason": str(doc["reason"]), "detail": dict(doc.get("detail") or {}),
                "wall_time_s": float(doc.get("wall_time_s") or 0.0), "run_id": doc.get("run_id")}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return {"reason": "latch_unreadable", "detail": {"error": f"{path}: {exc}"}, "wall_time_s": 0.0,
                "run_id": None}


def clear_latch(data_dir: Path) -> None:
    remove_durably(latch_path(data_dir))
