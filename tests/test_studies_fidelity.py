"""Checks behind explanations in docs/results.md that no study's own test covers."""

from __future__ import annotations

import pytest

from ppam_core.config import load_config
from ppam_core.params import calculated_ps_for


def _ps(*sets: str) -> float:
    return calculated_ps_for(load_config(None, ["trajectory.frequency_hz=1.5", *sets]))


def test_force_scale_moves_the_calculated_ps_by_a_constant_in_proportion_to_the_atmosphere():
    # p_s = B + s A: the shift is linear in the force scale s, the same at every frequency, and
    # scales with P_atm (only the atmospheric term of 3.12 keeps the scale), so not p_s ∝ 1/s
    base, plus10, plus30 = _ps(), _ps("model.muscle.force_scale=1.1"), _ps("model.muscle.force_scale=1.3")
    assert plus10 - base == pytest.approx(-0.55, abs=0.01)
    assert plus30 - base == pytest.approx(3.0 * (plus10 - base), rel=1e-6)
    at_2hz = calculated_ps_for(load_config(None, ["trajectory.frequency_hz=2", "model.muscle.force_scale=1.1"])) \
        - calculated_ps_for(load_config(None, ["trajectory.frequency_hz=2"]))
    assert at_2hz == pytest.approx(plus10 - base, rel=0.02)
    low_atm = _ps("model.pneumatics.atm_bar_abs=0.8", "model.muscle.force_scale=1.1") - _ps("model.pneumatics.atm_bar_abs=0.8")
    assert low_atm == pytest.approx(0.8 * (plus10 - base), rel=1e-6)
    assert base / plus10 != pytest.approx(1.1, rel=0.05)


def test_the_volume_scale_alone_leaves_the_calculated_ps_unchanged():
    assert _ps("model.muscle.volume_scale=1.1") == pytest.approx(_ps(), rel=1e-12)
