"""Shared fixtures.

- `default_config`, `joint` (session): the default ExperimentConfig and its joint parameters.
- `served` (module): ONE real `ppam serve` per worker (`serve_process.SHARED`: uvicorn on
  loopback, the rig process with the simulated rig, SQLite in its own data directory, operator
  token `serve_process.TOKEN`) for every test that needs the process; started on first use,
  stopped when the worker's next module needs it no more (`pytest_runtest_teardown`: idle, the
  pair costs ~2.4 % of a core) or at the end of the session; a later module that needs it starts
  it again. A module with a `served` fixture of its own does not use it. Tests share it, so a
  test leaves it as it found it: no run still going, the rig not tripped (or it resets it
  through `op`). Tests that kill or restart the service start
  their own with `serve_process.start_serve` instead.
- `browser` (module): one headless Debian Chromium per browser-test module (tests/browser_session.py).
- `api` (function): an anonymous httpx client of `served`.
- `op` (function): the operator's httpx client of `served` (the token). First it brings the
  service back to its starting state whatever ran before: a run still going is stopped, the
  control lease forced, the rig reset and the default configuration restored
  (`serve_process.fresh_service`).

Hypothesis runs without its per-example deadline (200 ms by default): a deadline is a wall-clock
assertion, and on a loaded host one example can take a second.

The suite runs on pytest-xdist workers (`make test`: `-n 3 --dist loadfile --no-loadscope-reorder`, so a module's
fixtures stay in one worker; each worker has its own session and its own `served`). The numba
kernels are cached on disk (ppam_core/jit.py) and compiled by `make setup`
(server/cli/warm_kernels.py); `pytest_configure` loads them (or compiles what changed since)
once, in the main process before any worker or server is spawned, so no test pays for a
compile inside a watched loop or a timeout. Each session gets its own
lock directory for the NI device locks (`PPAM_LOCK_DIR`): two workers' card tests (the labelled
nidaqmx double) must not contend for one `Dev1` lock in /tmp.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import httpx
import pytest
from hypothesis import HealthCheck, settings
from serve_process import AUTH, SHARED, Served, fresh_service

from ppam_core.config import ExperimentConfig, load_config
from ppam_core.params import joint_params

settings.register_profile("ppam", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ppam")


# The modules that take longest (processes, Chromium, real-time runs), started first so that the
# xdist workers, which take whole modules (--dist loadfile), finish together. `make test` passes
# --no-loadscope-reorder: by default xdist hands out the modules with the most tests first, which
# left the one-test install module (3 minutes) to start last, alone, at the end of the run.
SLOW_MODULES = ("test_install.py", "test_browser_two.py", "test_browser_observer.py", "test_browser.py",
                "test_workspace_browser.py", "test_browser_inputs.py", "test_browser_layout.py",
                "test_identify_browser.py", "test_rig_check.py", "test_hostile_web.py",
                "test_service_faults.py", "test_db_integrity.py", "test_load.py", "test_schema_fuzz.py",
                "test_data_dir_safety.py", "test_identify_api.py", "test_workspace_api.py", "test_series_api.py",
                "test_series_browser.py", "test_cli_series.py", "test_series.py", "test_identification_muscle.py",
                "test_rig_experiments.py", "test_faults_rig.py", "test_studies_output.py", "test_report.py")


def _uses_shared_serve(item: pytest.Item) -> bool:
    """The item needs the shared service: it asks for `served` (itself or through a fixture) and
    its module has no `served` fixture of its own."""
    module = getattr(item, "module", None)  # a Python test's (pytest.Function) module
    return module is not None and "served" in item.fixturenames and not hasattr(module, "served")


@pytest.hookimpl(trylast=True)  # after pytest's teardown of the item (and of its module when it was the last)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    if nextitem is None or nextitem.path == item.path or not _uses_shared_serve(item):
        return
    if not any(_uses_shared_serve(i) for i in item.session.items if i.path == nextitem.path):
        SHARED.stop()


def pytest_sessionfinish() -> None:
    SHARED.stop()


# Modules whose tests start real processes of their own (`ppam` commands, a service, a rig
# process, a pool of worker processes, a compiler): with the tests that use `served` or Chromium
# they are the `processes` tier, which `make check` leaves to `make test`.
PROCESS_MODULES = ("test_cli.py", "test_cli_rig.py", "test_controller_process.py", "test_data_dir_safety.py",
                   "test_db_integrity.py", "test_deployment.py", "test_estop_path.py", "test_faults_processes.py",
                   "test_install.py", "test_kernel_cache.py", "test_power_cut.py", "test_service_faults.py",
                   "test_storage_full.py", "test_daqmx_c.py", "test_identification.py", "test_truth.py",
                   "test_latch.py", "test_hostile_web.py", "test_series_api.py", "test_cli_series.py",
                   "test_closed_loop.py", "test_foxglove.py", "test_schema_fuzz.py", "test_studies_dask.py",
                   "test_executors.py")


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    # `-m "... not processes"` (make check): such a module is not even imported, in each worker
    # (~1.5 s of CPU per process for them all)
    if collection_path.name in PROCESS_MODULES and "not processes" in (config.getoption("markexpr") or ""):
        return True
    return None


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in PROCESS_MODULES or {"served", "browser"} & set(item.fixturenames):
            item.add_marker(pytest.mark.processes)
    rank = {name: i for i, name in enumerate(SLOW_MODULES)}
    # then the other modules that use the shared `served`: handed out early, so that a worker's
    # shared service is stopped once, when the worker moves on to the modules that need none
    shared = {item.path.name for item in items if _uses_shared_serve(item)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank) + (item.path.name not in shared)))  # stable


def pytest_configure(config: pytest.Config) -> None:
    if not hasattr(config, "workerinput"):  # the main process: once, before the workers start
        from server.cli.warm_kernels import warm_kernels

        warm_kernels()
    os.environ["PPAM_LOCK_DIR"] = tempfile.mkdtemp(prefix="ppam-locks-")  # per process: per worker


@pytest.fixture(scope="session")
def default_config() -> ExperimentConfig:
    return load_config()


@pytest.fixture(scope="session")
def joint(default_config):
    return joint_params(default_config)


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Served:
    """The worker's one shared real `ppam serve` (see the module docstring)."""
    return SHARED.get(lambda: tmp_path_factory.mktemp("served") / "data")


@pytest.fixture(scope="module")
def browser():
    """One headless Debian Chromium per browser-test module (tests/browser_session.py)."""
    from browser_session import chromium

    with chromium() as b:
        yield b


@pytest.fixture()
def api(served: Served) -> httpx.Client:
    """An anonymous client of the shared `served` service."""
    with httpx.Client(base_url=served.url, timeout=30.0) as c:
        yield c


@pytest.fixture()
def op(served: Served) -> httpx.Client:
    """The operator: token, the control lease, no run going, a reset rig, the default configuration."""
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as c:
        fresh_service(c)
        yield c
