"""The command-line worker pool (issue 12): small batches stay in this process, workers persist."""

from __future__ import annotations

import os

from ppam_core.studies.executor import map_tasks
from server.cli.executors import WorkerPool


def _pid(_: int) -> int:
    return os.getpid()


def test_worker_pool_runs_a_one_chunk_batch_here_and_keeps_its_workers_across_batches():
    with WorkerPool(2) as pool:
        assert map_tasks(pool, _pid, [0]) == [os.getpid()]
        assert not pool.started
        first = set(map_tasks(pool, _pid, list(range(16)), chunk_size=1))
        assert pool.started and os.getpid() not in first
        workers = set(pool.worker_pids())
        second = set(map_tasks(pool, _pid, list(range(16)), chunk_size=1))
        assert first <= workers and second <= workers  # the same worker processes, not new ones
        assert set(pool.worker_pids()) == workers
        assert map_tasks(pool, _pid, [0]) != [os.getpid()]  # once started, even one task goes out
