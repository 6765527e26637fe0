"""The muscle-function keys: model.muscle.force_scale and volume_scale scale what they name, in the
plant and in the controller's model, and their defaults change nothing."""

from __future__ import annotations

import numpy as np
import pytest

from ppam_core.config import load_config
from ppam_core.joint import muscle_geometry
from ppam_core.params import calculated_ps_for, controller_params, joint_params
from ppam_core.simulate import simulate

THETA_RAD = 0.05


def _geometry(sets: list[str]) -> tuple[float, ...]:
    return muscle_geometry(THETA_RAD, joint_params(load_config(None, sets)), 1)


def test_force_scale_scales_the_torque_function_and_nothing_else():
    eps, t, dt, v, dv = _geometry([])
    eps_s, t_s, dt_s, v_s, dv_s = _geometry(["model.muscle.force_scale=1.2"])
    assert (t_s, dt_s) == (pytest.approx(1.2 * t, rel=1e-12), pytest.approx(1.2 * dt, rel=1e-12))
    assert (eps_s, v_s, dv_s) == (eps, v, dv)


def test_volume_scale_scales_the_muscle_volume_but_not_the_dead_volume():
    dead = ["model.pneumatics.dead_volume_ml=10"]
    eps, t, dt, v, dv = _geometry(dead)
    eps_s, t_s, dt_s, v_s, dv_s = _geometry([*dead, "model.muscle.volume_scale=0.8"])
    assert v_s - 10e-6 == pytest.approx(0.8 * (v - 10e-6), rel=1e-12)
    assert dv_s == pytest.approx(0.8 * dv, rel=1e-12)
    assert (eps_s, t_s, dt_s) == (eps, t, dt)


def test_the_controller_models_the_plant_muscle_and_the_force_error_on_top_of_it():
    hat = controller_params(load_config(None, ["model.muscle.force_scale=1.2", "deviation.force=0.1"])).joint_hat
    assert hat.force_scale == pytest.approx(1.2 * 1.1, rel=1e-12)
    # a stronger muscle needs less stiffness parameter for the same stiffness: p_s = p t
    base = calculated_ps_for(load_config(None, ["controller.ps_mode='calculated'"]))
    strong = calculated_ps_for(load_config(None, ["controller.ps_mode='calculated'", "model.muscle.force_scale=1.2"]))
    assert strong < base


def test_default_muscle_scales_change_no_simulation_bit():
    short = ["run.duration_s=1", "energy.start_s=0.5"]
    plain = simulate(load_config(None, short))
    explicit = simulate(load_config(None, [*short, "model.muscle.force_scale=1", "model.muscle.volume_scale=1"]))
    assert np.array_equal(plain.records, explicit.records)
    changed = simulate(load_config(None, [*short, "model.muscle.volume_scale=1.1"]))
    assert not np.array_equal(plain.records, changed.records)
