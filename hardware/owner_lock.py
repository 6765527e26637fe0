"""One owner at a time for what two processes must never drive together: a data directory, an
NI device. An OS file lock (the `filelock` package: flock(2) on Linux, released by the kernel
when its holder dies, kill -9 included, so a crashed owner never leaves a stale lock), plus a
file beside it naming the holder's pid for the message the next claimant prints.

NI devices are claimed in the system's temporary directory (`$PPAM_LOCK_DIR` overrides it), one
lock per device name (`ppam-nidaq-Dev1.lock`): two data directories cannot both drive Dev1.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from filelock import FileLock, Timeout


class InUse(RuntimeError):
    """Somebody else holds it: `<what> is in use by process <pid>`."""


class OwnerLock:
    def __init__(self, lock_path: Path | str, what: str):
        self.lock_path = Path(lock_path)
        self.pid_path = self.lock_path.with_name(self.lock_path.name + ".pid")
        self.what = what
        self._lock = FileLock(str(self.lock_path), thread_local=False, blocking=False)

    def acquire(self) -> OwnerLock:
        """Take it now or raise InUse naming the holder; never waits."""
        self.lock_path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._lock.acquire()
        except Timeout:
            raise InUse(f"{self.what} is in use by process {self.holder_pid() or '(unknown)'}") from None
        tmp = self.pid_path.with_name(self.pid_path.name + ".tmp")
        tmp.write_text(f"{os.getpid()}\n")
        os.replace(tmp, self.pid_path)
        return self

    def holder_pid(self) -> int | None:
        try:
            return int(self.pid_path.read_text().strip())
        except (OSError, ValueError):
            return None

    @property
    def held(self) -> bool:
        return self._lock.is_locked

    def release(self) -> None:
        if self._lock.is_locked:
            try:
                if self.holder_pid() == os.getpid():
                    self.pid_path.unlink()
            except OSError:
                pass
            self._lock.release()

    def __enter__(self) -> OwnerLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def device_lock(device: str) -> OwnerLock:
    """The lock that makes one process the only user of NI device `device`."""
    lock_dir = Path(os.environ.get("PPAM_LOCK_DIR") or tempfile.gettempdir())
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in device)
    return OwnerLock(lock_dir / f"ppam-nidaq-{safe}.lock", f"NI device {device}")
