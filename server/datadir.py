"""The data directory as a whole: who owns it, and how files in it are replaced.

- One owner: the process that drives the rig on a data directory (`ppam serve`'s web process,
  which spawns the controller; `ppam run`, `ppam valve-test`, `ppam calibrate`) holds OS file
  locks on `DIR/ppam.lock` and on DIR itself for its life (hardware.owner_lock; the directory's
  lock holds when ppam.lock is deleted). A second one is refused with
  "data directory DIR is in use by process PID" and the CLI exits 2.
- Files are replaced atomically and durably: written to a temporary file beside the target,
  fsync'ed, renamed over it, and the directory fsync'ed, so a crash or power cut leaves the old
  or the new file, never a half-written one (latch.json excepted: it is rewritten in place,
  server/control/latch.py).
"""

from __future__ import annotations

import os
from pathlib import Path

from hardware.owner_lock import InUse, OwnerLock

LOCK_FILE = "ppam.lock"


class StartRefused(RuntimeError):
    """The service cannot start on this data directory (in use, a damaged database, a bad
    config.toml); the message says why and what to do. The CLI exits 2."""


def claim_data_dir(data_dir: Path | str) -> OwnerLock:
    """Take the data directory's owner lock now, or raise StartRefused naming the holder."""
    data_dir = Path(data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    try:
        return OwnerLock(data_dir / LOCK_FILE, f"data directory {data_dir}", directory=data_dir).acquire()
    except InUse as exc:
        raise StartRefused(str(exc)) from None


def fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_text(path: Path, text: str, backup: bool = False) -> None:
    """Replace `path` by `text` atomically and durably; `backup` keeps the previous file as
    `path.bak` (itself replaced atomically). Raises OSError (e.g. ENOSPC) with `path` unchanged."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        _write_synced(tmp, text.encode())
        if backup and path.is_file():
            bak_tmp = path.with_name(path.name + ".bak.tmp")
            _write_synced(bak_tmp, path.read_bytes())
            os.replace(bak_tmp, path.with_name(path.name + ".bak"))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def _write_synced(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
