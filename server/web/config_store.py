"""The operator's configuration as the web process keeps it: config.toml in the data directory,
loaded at start (a file that does not validate refuses the start, naming the key and its range),
validated whole before any change, written atomically with the previous file kept as
config.toml.bak, and a failed write (a full disk) that changes nothing and says so."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ppam_core.config import (
    TOML_ERRORS,
    ConfigError,
    ExperimentConfig,
    build_config,
    deep_merge,
    describe_validation_error,
    toml_problem,
)
from server.datadir import StartRefused, atomic_write_text
from server.runs.export import config_toml
from server.web.errors import Invalid, StorageFailed

CONFIG_FILE = "config.toml"


class ConfigStore:
    def __init__(self, data_dir: Path) -> None:
        self.data_dir = Path(data_dir)
        self.storage_error: str | None = None  # the last config write failed (cleared by the next success)
        self._config = self._load_config()

    def _load_config(self) -> ExperimentConfig:
        """The operator's config.toml, or the defaults when there is none. A file that does not
        validate is never replaced by defaults (the next change would overwrite the operator's
        file): the service refuses to start, naming the file, the key and the allowed range."""
        path = self.data_dir / CONFIG_FILE
        if not path.is_file():
            return ExperimentConfig()
        try:
            return build_config(tomllib.loads(path.read_text(encoding="utf-8")))
        except (OSError, *TOML_ERRORS) as exc:  # ConfigError is a ValueError
            problems = exc.problems if isinstance(exc, ConfigError) else [toml_problem(exc)]
            backup = path.with_name(path.name + ".bak")
            hint = f" (the previous version is {backup})" if backup.is_file() else ""
            raise StartRefused(f"{path}: " + "; ".join(problems) + f". Fix the file{hint}, or move it "
                               "away to start from the defaults.") from None

    def _save_config(self, cfg: ExperimentConfig) -> None:
        """Atomically and durably, keeping the previous file as config.toml.bak; a write that
        fails (a full disk) changes nothing and answers 507."""
        try:
            atomic_write_text(self.data_dir / CONFIG_FILE, config_toml(cfg), backup=True)
        except OSError as exc:
            self.storage_error = f"{self.data_dir / CONFIG_FILE}: {exc.strerror or exc}"
            raise StorageFailed(f"the configuration was not changed: {self.storage_error}") from None
        self.storage_error = None

    def _probe_storage(self) -> None:
        """After a failed config write: is the directory writable again? (a small durable write)"""
        probe = self.data_dir / ".write-probe"
        try:
            atomic_write_text(probe, "ok\n")
            probe.unlink()
        except OSError:
            return
        self.storage_error = None

    @property
    def config(self) -> ExperimentConfig:
        return self._config

    @staticmethod
    def validate(document: dict[str, Any], strict: bool = False) -> ExperimentConfig:
        """A whole configuration document, validated; `strict` (the HTTP API) takes JSON types as
        they are: no "2.0" strings for numbers, no 0/1 for booleans."""
        if not isinstance(document, dict):
            raise Invalid([f"the configuration must be a JSON object, not {type(document).__name__}"])
        try:
            if not strict:
                return build_config(document)
            return ExperimentConfig.model_validate(document, strict=True)
        except ConfigError as exc:
            raise Invalid(exc.problems) from None
        except ValidationError as exc:
            raise Invalid(describe_validation_error(exc)) from None

    def preview_update(self, partial: dict[str, Any], strict: bool = False) -> ExperimentConfig:
        """The current config with `partial` applied, validated; nothing is changed."""
        if not isinstance(partial, dict):
            raise Invalid([f"the configuration must be a JSON object, not {type(partial).__name__}"])
        return self.validate(deep_merge(self._config.model_dump(), partial), strict)
