"""The executors the offline commands (`ppam study`, `ppam identify`) hand to ppam_core.

A `WorkerPool` lives for the whole command: it forks its workers on the first batch worth
shipping and keeps them, with the numba kernels they loaded, for every later batch (an
identification sends one batch per solver iteration). Until then small batches run in this
process, so a study of one simulation costs what `ppam simulate` costs.

The workers are forked from this process after `warm_up` (when given) has loaded the kernels
here: they start with the machine code in memory instead of each loading it again (numba's
target set-up and the cache, ~0.3 s of CPU per process). A worker that dies (killed, out of
memory, a crash in compiled code) fails its batch with `WorkerCrashed`, which names it and how
it died; the pool then forks fresh workers for the next batch.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Any

from ppam_core.config import ConfigError
from server.heap import freeze_loaded_heap


class WorkerCrashed(RuntimeError):
    """A worker process died while a batch ran; the batch's results are lost."""


def _how_it_ended(exitcode: int | None) -> str:
    if exitcode is None:
        return "still running"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exited with status {exitcode}"


class WorkerPool(Executor):
    """`warm_up` runs here before the workers are forked; `meanwhile` on a thread here once they
    exist (a thread running during the fork would be copied half-way into every worker)."""

    def __init__(self, workers: int, warm_up: Callable[[], object] | None = None,
                 meanwhile: Callable[[], object] | None = None):
        self._max_workers = workers  # read by ppam_core.studies.executor.worker_count
        self._warm_up = warm_up
        self._meanwhile = meanwhile
        self._pool: ProcessPoolExecutor | None = None
        self._processes: list[multiprocessing.process.BaseProcess] = []

    @property
    def started(self) -> bool:
        return self._pool is not None

    def worker_pids(self) -> list[int]:
        return sorted(p.pid for p in self._processes if p.pid is not None)

    def runs_inline(self, n_chunks: int) -> bool:
        """One chunk and no workers yet: forking and loading kernels in a worker would only add."""
        return self._pool is None and n_chunks <= 1

    def _start(self) -> ProcessPoolExecutor:
        if self._warm_up is not None:
            self._warm_up()
            self._warm_up = None  # loaded here for good: a restarted pool inherits it too
        freeze_loaded_heap()  # here and in every worker forked below
        # fork, not spawn or forkserver: only a forked child inherits the kernels loaded here.
        pool = ProcessPoolExecutor(max_workers=self._max_workers, mp_context=multiprocessing.get_context("fork"))
        pool.submit(int).result()  # the fork context starts every worker now; keep them to report on
        self._processes = list(pool._processes.values())
        self._pool = pool
        _start_meanwhile(self._meanwhile)
        self._meanwhile = None
        return pool

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        pool = self._pool
        if pool is not None and getattr(pool, "_broken", False):
            self._discard()
            pool = None
        return (pool or self._start()).submit(fn, *args, **kwargs)

    def crash_report(self) -> str:
        """Which workers died and how (after a batch failed with BrokenProcessPool)."""
        if self._pool is not None:
            # The broken pool's own thread reaps its workers. Reading an exit code meanwhile can
            # lose it: of two threads in waitpid on one child, the loser gets no status (seen on
            # a loaded machine: the killed worker reported as still running).
            self._pool.shutdown(wait=True, cancel_futures=True)
        for p in self._processes:
            p.join(timeout=1.0)
        dead = [p for p in self._processes if p.exitcode not in (None, 0)] or self._processes
        what = ", ".join(f"{p.pid} ({_how_it_ended(p.exitcode)})" for p in dead)
        return f"a worker process died while running the batch: {what}; its results are lost"

    def _discard(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=cancel_futures)
            self._pool = None


@contextmanager
def worker_pool(workers: int, warm_up: Callable[[], object] | None = None,
                meanwhile: Callable[[], object] | None = None) -> Iterator[WorkerPool]:
    """A `WorkerPool` that is shut down on the way out, and whose broken batches raise `WorkerCrashed`."""
    pool = WorkerPool(workers, warm_up, meanwhile)
    try:
        yield pool
    except BrokenProcessPool as exc:
        raise WorkerCrashed(pool.crash_report()) from exc
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


@contextmanager
def open_executor(workers: int | None, dask_address: str | None, warm_up: Callable[[], object] | None = None,
                  meanwhile: Callable[[], object] | None = None) -> Iterator[Any]:
    """A Dask client when an address is given, else a worker pool (None = in-process for 1 worker).

    `warm_up` loads in this process what the pool's workers will run, before they are forked;
    `meanwhile` is work of this process that can overlap theirs (at once without a pool)."""
    if workers is not None and workers < 1:
        raise ConfigError([f"--workers {workers}: must be at least 1"])
    if dask_address:
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError([f"--dask {dask_address}: needs dask[distributed] (pip install -e '.[cluster]')"]) from None

        client = Client(dask_address)
        _start_meanwhile(meanwhile)
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    if n == 1:
        _start_meanwhile(meanwhile)
        yield None
        return
    with worker_pool(n, warm_up, meanwhile) as pool:
        yield pool


def _start_meanwhile(meanwhile: Callable[[], object] | None) -> None:
    if meanwhile is not None:
        threading.Thread(target=meanwhile, name="meanwhile", daemon=True).start()
