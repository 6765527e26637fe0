"""The thesis's simulation results (chapter 4.2) reproduced with SPEC's defaults."""

import pytest

from ppam_core.config import load_config
from ppam_core.records import SIGNAL_COLUMNS
from ppam_core.simulate import simulate

# Table 4.2, per period, total of both muscles.
TABLE_4_2 = {
    16: {"air_in_mg": 228.0, "air_out_mg": 228.0, "exergy_in_j": 37.4, "exergy_out_j": 13.8},
    32: {"air_in_mg": 35.6, "air_out_mg": 36.2, "exergy_in_j": 5.9, "exergy_out_j": 3.5},
}


@pytest.mark.parametrize("ps_nm", sorted(TABLE_4_2))
def test_table_4_2_air_mass_and_exergy_within_20_percent(ps_nm):
    result = simulate(load_config(sets=[f"controller.ps_nm={ps_nm}"]))
    table = result.energy.table(per_period=True)
    for quantity, thesis in TABLE_4_2[ps_nm].items():
        assert table[quantity]["total"] == pytest.approx(thesis, rel=0.20), quantity


def test_suitable_stiffness_cuts_exergy_several_times():
    soft = simulate(load_config(sets=["controller.ps_nm=16"])).energy.table(True)
    stiff = simulate(load_config(sets=["controller.ps_nm=32"])).energy.table(True)
    assert soft["exergy_in_j"]["total"] > 4 * stiff["exergy_in_j"]["total"]
    assert soft["valve_out_ms"]["total"] > 4 * stiff["valve_out_ms"]["total"]


CHIRP = [
    "trajectory.kind='chirp'", "trajectory.frequency_hz=1.5", "trajectory.frequency_end_hz=2.0",
    "trajectory.sweep_s=10", "run.duration_s=12",
]


def test_online_ps_on_chirp_cuts_exhaust_valve_action_at_least_3x():
    constant = simulate(load_config(sets=[*CHIRP, "controller.ps_mode='constant'", "controller.ps_nm=21"]))
    online = simulate(load_config(sets=[*CHIRP, "controller.ps_mode='online'"]))
    c_out = constant.energy.table(True)["valve_out_ms"]["total"]
    o_out = online.energy.table(True)["valve_out_ms"]["total"]
    assert c_out >= 3 * o_out
    assert online.rms_error_deg < 0.5
    ps = online.column("ps_nm")
    assert ps.min() >= 6.0 and ps.max() <= 40.0
    assert ps[-1] > ps[len(ps) // 5]  # stiffness follows the rising frequency


def test_tracking_with_deviating_model_keeps_rms_error_under_half_a_degree():
    deviating = simulate(load_config(sets=[
        "deviation.inertia=0.1", "deviation.cog=0.075", "deviation.mass=0.05", "deviation.force=0.05",
    ]))
    perfect = simulate(load_config())
    assert deviating.rms_error_deg < 0.5
    assert deviating.rms_error_deg != perfect.rms_error_deg  # the deviations reached the controller


def test_calculated_mode_uses_the_calculated_ps():
    result = simulate(load_config(sets=["controller.ps_mode='calculated'"]))
    assert result.ps_mean_nm == pytest.approx(34.9, rel=0.02)


def test_free_oscillation_closes_every_valve_after_release():
    result = simulate(load_config(sets=["trajectory.release_s=3.0", "run.duration_s=5", "energy.start_s=3.0"]))
    after = result.column("t_s") >= 3.0
    signals = result.records[after][:, SIGNAL_COLUMNS]
    assert signals.sum() == 0
    assert result.energy.table(False)["air_in_mg"]["total"] == 0.0


def test_leaving_the_fitted_contraction_range_is_reported():
    calm = simulate(load_config(sets=["run.duration_s=3"]))
    assert calm.warnings() == []
    wide = simulate(load_config(sets=["run.duration_s=3", "trajectory.amplitude_deg=10", "model.joint.eps_c_pct=30"]))
    assert any("extrapolating" in w for w in wide.warnings())
