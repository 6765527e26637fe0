"""The executors the offline commands (`ppam study`, `ppam identify`) hand to ppam_core.

A `WorkerPool` lives for the whole command: it forks its workers on the first batch worth
shipping and keeps them, with the numba kernels they loaded, for every later batch (an
identification sends one batch per solver iteration). Until then small batches run in this
process, so a study of one simulation costs what `ppam simulate` costs.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any

from ppam_core.config import ConfigError


class WorkerPool(Executor):
    def __init__(self, workers: int):
        self._max_workers = workers  # read by ppam_core.studies.executor.worker_count
        self._pool: ProcessPoolExecutor | None = None

    @property
    def started(self) -> bool:
        return self._pool is not None

    def worker_pids(self) -> list[int]:
        return [] if self._pool is None else sorted(self._pool._processes or {})

    def runs_inline(self, n_chunks: int) -> bool:
        """One chunk and no workers yet: forking and loading kernels in a worker would only add."""
        return self._pool is None and n_chunks <= 1

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self._max_workers)
        return self._pool.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=cancel_futures)
            self._pool = None


@contextmanager
def open_executor(workers: int | None, dask_address: str | None) -> Iterator[Any]:
    """A Dask client when an address is given, else a worker pool (None = in-process for 1 worker)."""
    if workers is not None and workers < 1:
        raise ConfigError([f"--workers {workers}: must be at least 1"])
    if dask_address:
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError([f"--dask {dask_address}: needs dask[distributed] (pip install -e '.[cluster]')"]) from None

        client = Client(dask_address)
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    if n == 1:
        yield None
        return
    with WorkerPool(n) as pool:
        yield pool
