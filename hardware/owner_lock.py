"""One owner at a time for what two processes must never drive together: a data directory, an
NI device. An OS file lock (the `filelock` package: flock(2) on Linux, released by the kernel
when its holder dies, kill -9 included, so a crashed owner never leaves a stale lock), plus a
file beside it naming the holder's pid for the message the next claimant prints.

A data directory is also locked itself (flock(2) on the directory, `directory=`): a lock file
can be deleted from under its holder, and the next claimant would then lock a new file of the
same name; the directory itself stays while the service's files are in it.

NI devices are claimed in the system's temporary directory (`$PPAM_LOCK_DIR` overrides it), one
lock per device name (`ppam-nidaq-Dev1.lock`): two data directories cannot both drive Dev1.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

from filelock import FileLock, Timeout


class InUse(RuntimeError):
    """Somebody else holds it: `<what> is in use by process <pid>`."""


class OwnerLock:
    """`directory`: also flock that directory (a data directory's lock file lives in it)."""

    def __init__(self, lock_path: Path | str, what: str, directory: Path | str | None = None):
        self.lock_path = Path(lock_path)
        self.pid_path = self.lock_path.with_name(self.lock_path.name + ".pid")
        self.what = what
        self.directory = None if directory is None else Path(directory)
        self._lock = FileLock(str(self.lock_path), thread_local=False, blocking=False)
        self._dir_fd: int | None = None
        self._depth = 0

    def acquire(self) -> OwnerLock:
        """Take it now or raise InUse naming the holder; never waits. Re-entrant: taken again by
        its holder (`with claim_data_dir(d):` takes it twice), it counts, and the last release frees it."""
        if self._depth:
            self._depth += 1
            return self
        self.lock_path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._lock.acquire()
        except Timeout:
            raise self._in_use() from None
        if self.directory is not None:
            try:
                self._dir_fd = _flock_directory(self.directory)
            except BlockingIOError:
                self._lock.release()
                raise self._in_use() from None
        tmp = self.pid_path.with_name(self.pid_path.name + ".tmp")
        tmp.write_text(f"{os.getpid()}\n")
        os.replace(tmp, self.pid_path)
        self._depth = 1
        return self

    def _in_use(self) -> InUse:
        return InUse(f"{self.what} is in use by process {self.holder_pid() or '(unknown)'}")

    def holder_pid(self) -> int | None:
        try:
            return int(self.pid_path.read_text().strip())
        except (OSError, ValueError):
            return None

    @property
    def held(self) -> bool:
        return self._lock.is_locked

    def release(self) -> None:
        if self._depth > 1:
            self._depth -= 1
            return
        self._depth = 0
        if self._lock.is_locked:
            try:
                if self.holder_pid() == os.getpid():
                    self.pid_path.unlink()
            except OSError:
                pass
            if self._dir_fd is not None:
                os.close(self._dir_fd)  # closing the only descriptor of its open file releases the flock
                self._dir_fd = None
            self._lock.release()

    def __enter__(self) -> OwnerLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _flock_directory(directory: Path) -> int:
    """An open descriptor of `directory` holding its exclusive flock; BlockingIOError if held.
    flock, not fcntl's record locks: those are dropped as soon as the process closes any other
    descriptor of the directory (every fsync of it does)."""
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BaseException:
        os.close(fd)
        raise
    return fd


def device_lock(device: str) -> OwnerLock:
    """The lock that makes one process the only user of NI device `device`."""
    lock_dir = Path(os.environ.get("PPAM_LOCK_DIR") or tempfile.gettempdir())
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in device)
    return OwnerLock(lock_dir / f"ppam-nidaq-{safe}.lock", f"NI device {device}")
