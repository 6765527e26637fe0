"""Configuration: DESIGN.md keys, SPEC defaults, TOML, --set, and errors that name key and range."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ppam_core.config import ConfigError, ExperimentConfig, load_config, parse_set, with_updates

DESIGN_KEYS = [
    "trajectory.kind", "trajectory.amplitude_deg", "trajectory.offset_deg", "trajectory.frequency_hz",
    "trajectory.frequency_end_hz", "trajectory.sweep_s", "run.duration_s", "energy.start_s",
    "controller.ps_mode", "controller.ps_nm", "controller.kp", "controller.kd", "controller.ki",
    "controller.sample_time_s", "model.pendulum.m1_kg", "model.pendulum.l1_m", "model.pendulum.m2_kg",
    "model.pendulum.l2_m", "model.pendulum.i2_kgm2", "model.pendulum.alpha", "model.joint.b_mm",
    "model.joint.lb_mm", "model.joint.d_mm", "model.joint.alpha_deg", "model.joint.eps_c_pct",
    "model.muscle.l0_mm", "model.pneumatics.polytropic_n", "model.pneumatics.dead_volume_ml",
    "model.pneumatics.valve_c", "model.pneumatics.valve_b", "model.pneumatics.supply_bar_abs",
    "model.pneumatics.atm_bar_abs", "model.pneumatics.valve_delay_s", "sensors.ideal",
    "deviation.inertia", "deviation.cog", "deviation.mass", "deviation.force",
]


@pytest.mark.parametrize("key", DESIGN_KEYS)
def test_every_design_key_exists(key):
    node = ExperimentConfig().model_dump()
    for part in key.split("."):
        node = node[part]


def test_spec_defaults():
    cfg = ExperimentConfig()
    assert (cfg.controller.kp, cfg.controller.kd, cfg.controller.ki) == (400.0, 40.0, 0.0)
    assert cfg.controller.sample_time_s == 0.002
    assert cfg.model.pneumatics.valve_delay_s == 0.001
    assert cfg.model.pneumatics.valve_c == 25.0 and cfg.model.pneumatics.valve_b == 0.30
    assert cfg.model.pneumatics.supply_bar_abs == 7.0 and cfg.model.pneumatics.polytropic_n == 1.4
    assert cfg.energy.start_s == 2.0
    assert cfg.controller.bangbang.table == "4.1"


def test_toml_file_and_set_overrides_combine():
    cfg = load_config('[trajectory]\nfrequency_hz = 1.5\n[controller]\nps_nm = 12\n', ["controller.ps_nm=14.5"])
    assert cfg.trajectory.frequency_hz == 1.5
    assert cfg.controller.ps_nm == 14.5


def test_unknown_key_is_refused_by_name():
    with pytest.raises(ConfigError, match=r"unknown key 'controller.kq'"):
        load_config(sets=["controller.kq=3"])


def test_out_of_range_value_names_key_and_range():
    with pytest.raises(ConfigError) as exc:
        load_config(sets=["trajectory.frequency_hz=9"])
    message = str(exc.value)
    assert "trajectory.frequency_hz" in message and "[0.1, 4]" in message


def test_wrong_type_names_key():
    with pytest.raises(ConfigError, match="controller.ps_mode"):
        load_config(sets=["controller.ps_mode='stiff'"])


def test_cross_field_rules_name_both_keys():
    with pytest.raises(ConfigError, match="energy.start_s.*run.duration_s"):
        load_config(sets=["run.duration_s=1", "energy.start_s=2"])
    with pytest.raises(ConfigError, match="controller.bangbang"):
        load_config(sets=["controller.bangbang.table='custom'", "controller.bangbang.d_mbar=-10"])


def test_trajectory_must_stay_in_the_muscles_range():
    with pytest.raises(ConfigError, match=r"offset_deg \+ trajectory.amplitude_deg"):
        load_config(sets=["trajectory.amplitude_deg=20", "trajectory.offset_deg=15"])


def test_rejected_update_leaves_the_original_untouched():
    cfg = load_config()
    with pytest.raises(ConfigError):
        with_updates(cfg, {"controller": {"kp": 100.0, "kd": -1.0}})
    assert cfg.controller.kp == 400.0


def test_malformed_set_is_refused():
    for bad in ("controller.kp", "=3", "a..b=1"):
        with pytest.raises(ConfigError, match="dotted.key=value"):
            parse_set(bad)


@given(value=st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6))
def test_set_either_applies_in_range_or_names_the_range(value):
    try:
        cfg = load_config(sets=[f"controller.kd={value!r}"])
    except ConfigError as exc:
        assert not 0.0 <= value <= 500.0
        assert "controller.kd" in str(exc) and "[0, 500]" in str(exc)
    else:
        assert 0.0 <= value <= 500.0 and cfg.controller.kd == pytest.approx(value)


@given(key=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12))
def test_set_of_any_unknown_controller_key_is_refused(key):
    if key in ExperimentConfig().controller.model_dump():
        return
    with pytest.raises(ConfigError, match=f"unknown key 'controller.{key}'"):
        load_config(sets=[f"controller.{key}=1"])
