"""No dead code: vulture over the packages, with vulture_whitelist.py (the names used only by a
framework, a serialiser, a string or the tests, each with why), finds nothing. Its paths and
confidence are pyproject.toml's [tool.vulture], what `.venv/bin/vulture` alone runs."""

from __future__ import annotations

import tomllib
from pathlib import Path

from vulture import Vulture

REPO = Path(__file__).resolve().parents[1]


def test_vulture_finds_no_unused_code_outside_its_whitelist() -> None:
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["vulture"]
    scan = Vulture()
    scan.scavenge([str(REPO / p) for p in config["paths"]])
    unused = [item.get_report() for item in scan.get_unused_code(min_confidence=config["min_confidence"])]
    assert unused == [], "\n".join(unused) + "\n(delete it, or say in vulture_whitelist.py why it is used)"
