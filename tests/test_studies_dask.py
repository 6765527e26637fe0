"""Studies give the same numbers on a real Dask cluster as in-process."""

from __future__ import annotations

import pytest

from ppam_core.config import load_config
from ppam_core.studies.executor import worker_count
from ppam_core.studies.free_oscillation import run_free_oscillation
from ppam_core.studies.sweep import ps_grid_nm, run_sweep


@pytest.fixture(scope="module")
def client():
    # imported here, not at collection: distributed costs every test worker ~0.6 s to import
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    )
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


def test_sweep_on_a_local_dask_cluster_equals_the_in_process_sweep(client):
    base = load_config()
    grid = ps_grid_nm(30, 38, 2)
    seen = []
    on_dask = run_sweep(base, [1.75, 2.0], grid, client, progress=lambda n, total: seen.append((n, total)))
    in_process = run_sweep(base, [1.75, 2.0], grid)
    assert on_dask.to_json() == in_process.to_json()
    assert sum(n for n, _ in seen) == 10


def test_worker_count_of_a_dask_client_is_its_thread_total(client):
    assert worker_count(client) == 2


def test_free_oscillation_on_dask_equals_in_process(client):
    base = load_config()
    kwargs = {"ps_values_nm": (19.0, 30.0), "release_s": 2.0, "plotted_ps_nm": (19.0,)}
    on_dask = run_free_oscillation(base, executor=client, **kwargs)
    in_process = run_free_oscillation(base, **kwargs)
    assert on_dask.to_json() == in_process.to_json()
    assert (on_dask.records[19.0] == in_process.records[19.0]).all()
