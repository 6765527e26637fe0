"""The hidden truth of a simulated rig: `model.*` values its plant uses instead of the configured
model (`--truth TRUTH.toml`). They stand for the physical rig, so nothing but the SimRig's plant
sees them: the controller, the offline simulator and the API keep the configured model, and a
run records only the file's sha256.

A truth file holds `[model.*]` tables with the configuration's own key names and ranges; keys it
leaves out follow the configured model.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

from ppam_core.config import ConfigError, ExperimentConfig, build_config, parse_toml, with_updates


@dataclass(frozen=True)
class PlantTruth:
    model: dict[str, Any]  # a partial, nested `model` section
    sha256: str

    def plant_config(self, configured: ExperimentConfig) -> ExperimentConfig:
        """The configuration the truth rig's plant runs: the configured one with the truth's model."""
        return with_updates(configured, {"model": self.model})


def parse_truth(text: str, source: str = "truth file") -> PlantTruth:
    """Validated by the configuration schema, so a bad key or value is named with its range."""
    data = parse_toml(text, source)
    others = sorted(set(data) - {"model"})
    if others:
        raise ConfigError([f"{source}: only [model.*] keys are allowed in a truth, got {', '.join(others)}"])
    model = data.get("model", {})
    if not isinstance(model, dict):
        raise ConfigError([f"{source}: 'model' must be a table"])
    build_config({"model": model})  # names the key and its range on a bad value
    return PlantTruth(model=model, sha256=hashlib.sha256(text.encode()).hexdigest())
