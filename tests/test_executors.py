"""The command-line worker pool: small batches stay in this process, workers persist
across batches with the kernels forked into them, a dead worker is named and replaced, and
nothing is left running afterwards. The web process's study pool: spawned, kept, stopped on close;
a stopped batch leaves nothing queued."""

from __future__ import annotations

import os
import signal
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import pytest

from ppam_core.config import load_config
from ppam_core.simulate import simulate, simulate_kernel
from ppam_core.studies.executor import map_tasks
from ppam_core.studies.runs import load_kernels
from ppam_core.studies.sweep import run_sweep, sweep_config
from server.cli.executors import WorkerCrashed, WorkerPool, worker_pool
from server.web.study_pool import StudyPool


def _pid(_: int) -> int:
    return os.getpid()


def _kernels_in_memory(_: int) -> tuple[int, bool]:
    """Asked before this task simulates anything: whether the simulator's kernel is already here."""
    return os.getpid(), bool(simulate_kernel.overloads)


def _dies_on_3(x: int) -> int:
    if x == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    return x


def _loaded_here(module: str) -> tuple[int, bool]:
    return os.getpid(), module in sys.modules


_GATE = threading.Event()


def _first_at_once_the_rest_held(x: int) -> int:
    if x:
        _GATE.wait(60)  # held until the test has seen the batch stop: nothing finishes by timing
    return x


_TEST_PROCESS = os.getpid()


def _simulation_that_kills_its_worker(task):
    if os.getpid() != _TEST_PROCESS:
        os.kill(os.getpid(), signal.SIGKILL)
    raise AssertionError("a batch of several runs should have gone to the workers")


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # a joined (reaped) child no longer exists; a zombie still would
    except ProcessLookupError:
        return True
    return False


@pytest.fixture(scope="module")
def base():
    return load_config(None, ["run.duration_s=3", "energy.start_s=1"])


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


def test_workers_are_forked_with_the_kernels_that_the_warm_up_loaded():
    with WorkerPool(2, warm_up=load_kernels) as pool:
        seen = map_tasks(pool, _kernels_in_memory, list(range(8)), chunk_size=1)
    assert {pid for pid, _ in seen} <= set(pool.worker_pids())
    assert all(loaded for _, loaded in seen)  # no worker had to load (or compile) the kernel itself


def test_sweeps_batched_on_persistent_workers_equal_single_simulations(base):
    grid = [float(ps) for ps in range(20, 40)]  # chunks of whole lockstep batches, a tail of single runs
    with worker_pool(2, warm_up=load_kernels) as pool:
        first = run_sweep(base, [2.0, 1.75], grid, pool)
        workers = pool.worker_pids()
        second = run_sweep(base, [1.5], grid, pool)
        assert pool.worker_pids() == workers  # the second batch ran on the same processes
    for sweep in first.frequencies + second.frequencies:
        for row in sweep.rows:
            single = simulate(sweep_config(base, sweep.frequency_hz, row.ps_nm))
            table = single.energy.table(per_period=True)
            # the batch ran in lockstep lanes: the same valve commands, the figures to rounding
            assert (row.valve_in_ms, row.valve_out_ms) == (table["valve_in_ms"]["total"], table["valve_out_ms"]["total"])
            assert (row.exergy_in_j, row.air_in_mg, row.rms_error_deg) == pytest.approx(
                (table["exergy_in_j"]["total"], table["air_in_mg"]["total"], single.rms_error_deg), rel=1e-9)


def test_a_killed_worker_is_named_and_the_next_batch_runs_on_new_workers():
    with WorkerPool(2) as pool:
        map_tasks(pool, _pid, list(range(4)), chunk_size=1)
        before = set(pool.worker_pids())
        with pytest.raises(BrokenProcessPool):
            map_tasks(pool, _dies_on_3, list(range(8)), chunk_size=1)
        assert "killed by SIGKILL" in pool.crash_report()
        assert map_tasks(pool, _dies_on_3, [0, 1, 2, 4, 5], chunk_size=1) == [0, 1, 2, 4, 5]
        assert set(pool.worker_pids()).isdisjoint(before)
    assert all(_gone(pid) for pid in before | set(pool.worker_pids()))


def test_the_command_pool_reports_a_crash_as_one_error_and_leaves_no_process_behind():
    with pytest.raises(WorkerCrashed, match=r"worker process died .*killed by SIGKILL"):
        with worker_pool(2) as pool:
            map_tasks(pool, _pid, list(range(4)), chunk_size=1)
            pids = pool.worker_pids()
            map_tasks(pool, _dies_on_3, list(range(8)), chunk_size=1)
    assert len(pids) == 2 and all(_gone(pid) for pid in pids)
    with worker_pool(2) as pool:
        map_tasks(pool, _pid, list(range(4)), chunk_size=1)
        pids = pool.worker_pids()
    assert all(_gone(pid) for pid in pids)


def test_ppam_study_names_a_killed_worker_in_one_line_and_exits_1_writing_nothing(capsys, tmp_path, monkeypatch):
    import ppam_core.studies.sweep as sweep_module
    from server.cli.main import main

    monkeypatch.setattr(sweep_module, "SIMULATIONS", _simulation_that_kills_its_worker)  # forked into the workers
    rc = main(["study", "sweep", "--frequencies", "2", "--ps-range", "20:23:1", "--workers", "2", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 1
    assert "ppam study: error: a worker process died while running the batch" in err and "SIGKILL" in err
    assert "Traceback" not in err and list(tmp_path.iterdir()) == []


class _RecordingPool(ThreadPoolExecutor):
    def __init__(self) -> None:
        super().__init__(max_workers=1)
        self.futures: list = []

    def submit(self, *args, **kwargs):
        future = super().submit(*args, **kwargs)
        self.futures.append(future)
        return future


def test_a_stopped_batch_leaves_no_work_queued_on_the_pool() -> None:
    pool = _RecordingPool()

    def cancel_after_the_first(n_done: int, _total: int) -> None:
        if n_done:
            raise KeyboardInterrupt  # what the dashboard's Cancel raises in its progress callback, here any exception

    try:
        with pytest.raises(KeyboardInterrupt):
            map_tasks(pool, _first_at_once_the_rest_held, list(range(20)), progress=cancel_after_the_first,
                      chunk_size=1)
    finally:
        _GATE.set()
        pool.shutdown(wait=True)
    ran = [f for f in pool.futures if not f.cancelled()]
    assert len(pool.futures) == 20 and len(ran) <= 2  # the one that finished, and the one picked up then if any


def test_the_web_study_pool_spawns_one_fresh_worker_keeps_it_and_stops_it_on_close() -> None:
    import xml.dom.minidom  # noqa: F401  - imported here only: a forked worker would have it too

    pool = StudyPool()
    first_pid, inherited = pool.executor().submit(_loaded_here, "xml.dom.minidom").result(timeout=120)
    assert not inherited  # a fresh interpreter: no lock or thread state of the web process came along
    assert pool.executor().submit(_pid, 0).result(timeout=60) == first_pid  # kept across batches
    pool.close()
    with pytest.raises(ProcessLookupError):
        os.kill(first_pid, 0)
