"""The interlock's latch, kept in the data directory (`DIR/latch.json`) so that it survives the
process: written (fsync'ed) the moment the interlock latches, cleared when an operator resets
it. Every rig service that starts on the directory reads it and starts tripped with the stored
cause. A deliberate shutdown of the service is not stored: it is no fault.

The file's space is reserved when the service starts (`reserve_latch`, before anything can
trip): LATCH_BYTES allocated, and every save and clear rewrites those same bytes in place (the
document padded with spaces, fsync'ed). So a latch is stored on a full disk too: a temporary
file and a rename would need a new block just when the disk may have none. A write torn by a
power cut leaves a mix of two documents, which does not parse: read as a latch (the safe side).

File: {"reason", "detail", "wall_time_s", "pid", "run_id"} while latched, {"latched": false}
once cleared. A file that cannot be read is taken as a latch too (reason "latch_unreadable").
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

from hardware.interlock import TripRecord
from server.datadir import StartRefused, fsync_dir

LATCH_FILE = "latch.json"
LATCH_BYTES = 4096
NOT_STORED = ("shutdown",)  # the service was stopped on purpose: nothing for the next one to clear
CLEARED = {"latched": False}


def latch_path(data_dir: Path) -> Path:
    return Path(data_dir) / LATCH_FILE


def reserve_latch(data_dir: Path) -> None:
    """Allocate latch.json's LATCH_BYTES (a new file holds the cleared document; a stored latch,
    in this format or an older unpadded one, is kept), or raise StartRefused: a service that
    could not store its latch must not start."""
    path = latch_path(data_dir)
    created = not path.exists()
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            os.posix_fallocate(fd, 0, LATCH_BYTES)
            if created:
                os.pwrite(fd, _padded(CLEARED), 0)
            os.fsync(fd)
        finally:
            os.close(fd)
        fsync_dir(path.parent)
    except OSError as exc:
        if created:
            path.unlink(missing_ok=True)
        full = ": the disk is full, free some space" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else ""
        raise StartRefused(f"cannot reserve {path} ({LATCH_BYTES} bytes for the interlock latch): "
                           f"{exc.strerror or exc}{full}") from None


def save_latch(data_dir: Path, rec: TripRecord, run_id: int | None) -> None:
    doc = {"reason": rec.reason, "detail": rec.detail, "wall_time_s": rec.wall_time_s, "pid": os.getpid(),
           "run_id": run_id}
    try:
        data = _padded(doc)
    except ValueError:  # a detail too long for the reserved bytes: the cause is what must be kept
        data = _padded({**doc, "detail": {"detail_dropped": "too long to store"}})
    _write_in_place(latch_path(data_dir), data)


def clear_latch(data_dir: Path) -> None:
    _write_in_place(latch_path(data_dir), _padded(CLEARED))


def load_latch(data_dir: Path) -> dict | None:
    path = latch_path(data_dir)
    try:
        # NULs: the reservation's allocation beyond an older, unpadded file, or a reservation cut
        # short before its first write (nothing could trip before it completed)
        text = path.read_bytes().rstrip(b"\0").decode()
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        return _unreadable(path, exc)
    if not text.strip():
        return None
    try:
        doc = json.loads(text)
        if doc == CLEARED:
            return None
        return {"reason": str(doc["reason"]), "detail": dict(doc.get("detail") or {}),
                "wall_time_s": float(doc.get("wall_time_s") or 0.0), "run_id": doc.get("run_id")}
    except (ValueError, KeyError, TypeError) as exc:
        return _unreadable(path, exc)


def _unreadable(path: Path, exc: Exception) -> dict:
    return {"reason": "latch_unreadable", "detail": {"error": f"{path}: {exc}"}, "wall_time_s": 0.0, "run_id": None}


def _padded(doc: dict) -> bytes:
    data = (json.dumps(doc, default=str, indent=1) + "\n").encode()
    if len(data) > LATCH_BYTES:
        raise ValueError(f"latch document of {len(data)} bytes exceeds {LATCH_BYTES}")
    return data.ljust(LATCH_BYTES)


def _write_in_place(path: Path, data: bytes) -> None:
    """Over the reserved bytes: no new block is needed, so this works on a full disk."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)  # removed under the service: stored if space allows
    try:
        os.pwrite(fd, data, 0)
        os.fsync(fd)
    finally:
        os.close(fd)
    fsync_dir(path.parent)
