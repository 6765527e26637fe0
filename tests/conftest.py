from __future__ import annotations

import httpx
import pytest
from serve_process import AUTH, Served

from ppam_core.config import ExperimentConfig, load_config
from ppam_core.params import joint_params


@pytest.fixture(scope="session")
def default_config() -> ExperimentConfig:
    return load_config()


@pytest.fixture(scope="session")
def joint(default_config):
    return joint_params(default_config)


@pytest.fixture()
def api(served: Served) -> httpx.Client:
    """An anonymous client of the module's `served` service."""
    with httpx.Client(base_url=served.url, timeout=30.0) as c:
        yield c


@pytest.fixture()
def op(served: Served) -> httpx.Client:
    """The operator: token, the control lease, and a reset rig."""
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as c:
        c.post("/api/lease", json={"force": True})
        c.post("/api/reset")
        yield c
