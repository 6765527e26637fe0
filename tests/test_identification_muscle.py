"""Identification of the muscle functions (the thesis never measured the volume, L1536): the scale
factors on the force fit (Table 2.1) and the volume fit (Table 2.2) recovered from a hidden truth,
recorded through non-ideal sensors (tests/truth_records.py)."""

from __future__ import annotations

import pytest
from truth_records import TRUTH, as_record, measured_rows

from ppam_core.identification.fit import identify
from ppam_core.identification.menu import MENU, parse_keys, with_values

TRACKING = ["run.duration_s=2", "energy.start_s=0.5", "sensors.ideal=false"]
MUSCLE_TRUTH = {"model.muscle.force_scale": 0.92, "model.muscle.volume_scale": 1.12}


def test_the_menu_offers_the_muscle_functions_scale_factors():
    assert {"model.muscle.force_scale", "model.muscle.volume_scale"} <= set(MENU)
    assert "offset" in MENU["model.pneumatics.dead_volume_ml"].description


@pytest.fixture(scope="module")
def tracked():
    """The hidden truth's tracking record, and both scale factors identified from it."""
    cfg, rows = measured_rows(TRACKING, MUSCLE_TRUTH)
    rec = as_record("tracking", cfg, rows)
    return cfg, rec, identify([rec], parse_keys("model.muscle.force_scale,model.muscle.volume_scale"), cfg)


def test_identify_recovers_the_force_and_volume_scale_of_a_hidden_truth(tracked):
    result = tracked[2]
    est = {p.key: p for p in result.parameters}
    assert all(p.identifiable for p in result.parameters), result.warnings
    for key, truth in MUSCLE_TRUTH.items():
        assert est[key].initial == 1.0
        assert est[key].value == pytest.approx(truth, rel=0.01), key
        assert abs(est[key].value - truth) <= 3.0 * est[key].stderr + 1e-4, (key, est[key].value, est[key].stderr)


def test_a_wrong_volume_scale_is_not_absorbed_by_the_force_scale(tracked):
    # with only the force free, a hidden 12 % larger volume leaves the pressures unexplained
    cfg, rec, both = tracked
    force_only = identify([rec], parse_keys("model.muscle.force_scale"),
                          with_values(cfg, {"model.muscle.volume_scale": 1.0}))
    assert force_only.rms_after["p1_bar"] > 2.0 * both.rms_after["p1_bar"]


def test_a_vented_swing_separates_the_force_scale_from_the_mass():
    # Tracking alone sees the torque per unit of inertia and gravity: m1 and the force scale move
    # together (correlated +1.000, both biased). Vented, the muscles give no torque and the swing
    # fixes m1 alone (D and M_g); with it the force scale comes out right.
    truth = {**TRUTH, **MUSCLE_TRUTH}
    cfg, rows = measured_rows(TRACKING, truth)
    vented_cfg, vented_rows = measured_rows(
        ["run.duration_s=3", "energy.start_s=0.5", "sensors.ideal=false", "trajectory.release_s=1",
         "trajectory.release_valves='vented'"], truth, seed=2)
    records = [as_record("tracking", cfg, rows), as_record("vented-oscillation", vented_cfg, vented_rows)]
    base = with_values(cfg, {k: v for k, v in TRUTH.items() if k != "model.pendulum.m1_kg"})
    keys = "model.pendulum.m1_kg,model.muscle.force_scale,model.muscle.volume_scale"
    est = {p.key: p for p in identify(records, parse_keys(keys), base).parameters}
    assert est["model.pendulum.m1_kg"].value == pytest.approx(TRUTH["model.pendulum.m1_kg"], rel=0.01)
    for key, value in MUSCLE_TRUTH.items():
        assert est[key].value == pytest.approx(value, rel=0.01), key
