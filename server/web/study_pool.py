"""The web process's worker for the dashboard's sweeps and identifications.

Spawned, not forked: the web process runs threads (uvicorn, viser, the dashboard's updater), and
a forked child inherits every lock one of them held at that instant, held for ever. Such a child
hangs, and so did the service's exit, which waits for it (`ppam serve` killed after 20 s, seen
after a cancelled dashboard sweep). One worker, so that the rig process keeps a core; started at
the first use and kept, with the kernels it loaded, until the service closes.
"""

from __future__ import annotations

import multiprocessing
import threading
from concurrent.futures import ProcessPoolExecutor


class StudyPool:
    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def executor(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is not None and getattr(self._pool, "_broken", False):
                self._pool.shutdown(wait=False, cancel_futures=True)  # a worker died: start afresh
                self._pool = None
            if self._pool is None:
                self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
            return self._pool

    def close(self) -> None:
        """Queued work is dropped and the worker stopped (a simulation has nothing to save)."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is None:
            return
        workers = list((pool._processes or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for process in workers:
            process.terminate()
        for process in workers:
            process.join(5.0)
        pool.shutdown(wait=True)
