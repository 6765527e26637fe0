from __future__ import annotations

import pytest

from ppam_core.config import ExperimentConfig, load_config
from ppam_core.params import joint_params


@pytest.fixture(scope="session")
def default_config() -> ExperimentConfig:
    return load_config()


@pytest.fixture(scope="session")
def joint(default_config):
    return joint_params(default_config)
