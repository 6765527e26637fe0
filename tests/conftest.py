"""Shared fixtures.

- `default_config`, `joint` (session): the default ExperimentConfig and its joint parameters.
- `served` (session): ONE real `ppam serve` (uvicorn on loopback, the controller process with
  the simulated rig, SQLite in its own data directory, operator token `serve_process.TOKEN`)
  for every test that needs the process; started on first use, stopped at the end of the
  session. Tests share it, so a test leaves it as it found it: no run still going, the rig
  not tripped (or it resets it through `op`). Tests that kill or restart the service start
  their own with `serve_process.start_serve` instead.
- `api` (function): an anonymous httpx client of `served`.
- `op` (function): the operator's httpx client of `served` (the token): it forces the control
  lease, resets the rig and restores the default configuration first, so every test starts
  from the same state whatever ran before it.
- `app_client` (module): FastAPI's TestClient on the web app in this process, talking to a real
  rig service (its own controller process, simulated rig, SQLite) with the operator token:
  for API tests that need the app and a real rig but not a `ppam serve` process.

The numba kernels are cached on disk (ppam_core/jit.py); `_warm_kernels` compiles them once at
the start of the session, so no test pays for a compile inside a watched loop or a timeout.
"""

from __future__ import annotations

import httpx
import pytest
from serve_process import AUTH, Served, start_serve, stop_serve

from ppam_core.config import ExperimentConfig, load_config
from ppam_core.params import joint_params


@pytest.fixture(scope="session", autouse=True)
def _warm_kernels() -> None:
    """Compile (or load from the on-disk cache) every kernel once per session: one short
    offline simulation calls the plant, controller and energy kernels."""
    from ppam_core.simulate import simulate

    simulate(load_config(sets=["run.duration_s=0.1", "energy.start_s=0.0"]))


@pytest.fixture(scope="session")
def default_config() -> ExperimentConfig:
    return load_config()


@pytest.fixture(scope="session")
def joint(default_config):
    return joint_params(default_config)


@pytest.fixture(scope="session")
def served(tmp_path_factory: pytest.TempPathFactory) -> Served:
    """The session's one real `ppam serve` (see the module docstring)."""
    s = start_serve(tmp_path_factory.mktemp("served") / "data")
    yield s
    stop_serve(s)


@pytest.fixture()
def api(served: Served) -> httpx.Client:
    """An anonymous client of the shared `served` service."""
    with httpx.Client(base_url=served.url, timeout=30.0) as c:
        yield c


@pytest.fixture()
def op(served: Served) -> httpx.Client:
    """The operator: token, the control lease, a reset rig and the default configuration."""
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as c:
        c.post("/api/lease", json={"force": True})
        c.post("/api/reset")
        c.put("/api/config", json={})
        yield c
