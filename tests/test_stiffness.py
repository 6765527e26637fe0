"""Stiffness parameter p_s and the closed-muscle natural frequency (SPEC §8, thesis Table 4.3)."""

import math

import numpy as np
import pytest

from ppam_core import plant as pl
from ppam_core.config import PLANT_STEP_S, load_config
from ppam_core.joint import muscle_geometry
from ppam_core.params import calculated_ps_for, joint_params, plant_params
from ppam_core.pendulum import pendulum_model
from ppam_core.plant import Plant, initial_state
from ppam_core.simulate import simulate
from ppam_core.stiffness import linearised_natural_frequency_hz

SPEC_PS = {1.5: 14.0, 1.75: 23.7, 2.0: 34.9, 2.25: 47.6}
TABLE_4_3_PS = {1.5: 12.6, 1.75: 21.4, 2.0: 31.7, 2.25: 43.2}


@pytest.mark.parametrize("frequency_hz", sorted(SPEC_PS))
def test_calculated_ps_matches_spec_within_2_percent(frequency_hz):
    cfg = load_config(sets=[f"trajectory.frequency_hz={frequency_hz}"])
    assert calculated_ps_for(cfg) == pytest.approx(SPEC_PS[frequency_hz], rel=0.02)


@pytest.mark.parametrize("frequency_hz", sorted(TABLE_4_3_PS))
def test_calculated_ps_matches_table_4_3_within_15_percent(frequency_hz):
    cfg = load_config(sets=[f"trajectory.frequency_hz={frequency_hz}"])
    assert calculated_ps_for(cfg) == pytest.approx(TABLE_4_3_PS[frequency_hz], rel=0.15)


@pytest.mark.parametrize("frequency_hz", sorted(SPEC_PS))
def test_natural_frequency_at_calculated_ps_equals_trajectory_frequency(frequency_hz):
    cfg = load_config(sets=[f"trajectory.frequency_hz={frequency_hz}"])
    pm = pendulum_model(cfg.model.pendulum)
    ps_nm = calculated_ps_for(cfg)
    fn = linearised_natural_frequency_hz(joint_params(cfg), 1.4, 1.0, pm.inertia_kgm2, pm.gravity_moment_nm, ps_nm)
    assert fn == pytest.approx(frequency_hz, rel=0.01)


def _free_oscillation_frequency_hz(cfg, ps_nm, duration_s=4.0):
    prm = plant_params(cfg)
    t1 = muscle_geometry(0.0, prm.joint, 1)[1]
    t2 = muscle_geometry(0.0, prm.joint, 2)[1]
    y = initial_state(prm, 0.0, ps_nm / t1, ps_nm / t2)
    y[pl.OMEGA] = 0.01  # a small kick: the linearisation must hold
    plant = Plant(prm, y, PLANT_STEP_S, 0.0)
    closed = np.zeros(8, dtype=np.int64)
    dt = 0.0005
    theta = []
    for _ in range(int(duration_s / dt)):
        plant.advance(closed, dt)
        theta.append(plant.y[pl.THETA])
    theta = np.array(theta)
    up = np.where((theta[:-1] < 0) & (theta[1:] >= 0))[0]
    crossings = (up + theta[up] / (theta[up] - theta[up + 1])) * dt
    return (len(crossings) - 1) / (crossings[-1] - crossings[0])


@pytest.mark.parametrize("ps_nm", [12.0, 20.0, 35.0])
def test_linearised_frequency_matches_simulated_free_oscillation_within_1_percent(default_config, ps_nm):
    pm = pendulum_model(default_config.model.pendulum)
    predicted = linearised_natural_frequency_hz(
        joint_params(default_config), 1.4, 1.0, pm.inertia_kgm2, pm.gravity_moment_nm, ps_nm
    )
    assert _free_oscillation_frequency_hz(default_config, ps_nm) == pytest.approx(predicted, rel=0.01)


def test_stiffer_setting_oscillates_faster(default_config):
    pm = pendulum_model(default_config.model.pendulum)
    jp = joint_params(default_config)
    freqs = [linearised_natural_frequency_hz(jp, 1.4, 1.0, pm.inertia_kgm2, pm.gravity_moment_nm, ps) for ps in (10, 20, 30, 40)]
    assert all(a < b for a, b in zip(freqs, freqs[1:], strict=False))
    assert freqs[0] > math.sqrt(pm.gravity_moment_nm / pm.inertia_kgm2) / (2 * math.pi)


def test_calculated_mode_runs_at_the_calculated_ps_of_spec():
    result = simulate(load_config(sets=["controller.ps_mode='calculated'"]))
    assert result.ps_mean_nm == pytest.approx(SPEC_PS[2.0], rel=0.02)
