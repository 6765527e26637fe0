"""Invariants of the plant (SPEC §§5-6): air mass, energy, and an independent integrator."""

import math

import numpy as np
import pytest

from ppam_core import plant as pl
from ppam_core.config import PLANT_STEP_S
from ppam_core.joint import closed_muscle_pressure_bar, muscle_geometry
from ppam_core.params import plant_params
from ppam_core.plant import Plant, initial_state, plant_rhs

CLOSED = np.zeros(8, dtype=np.int64)


def _holding_state(cfg, theta_rad=0.0, omega_rad_s=0.0, ps_nm=20.0):
    prm = plant_params(cfg)
    t1 = muscle_geometry(theta_rad, prm.joint, 1)[1]
    t2 = muscle_geometry(theta_rad, prm.joint, 2)[1]
    y = initial_state(prm, theta_rad, ps_nm / t1, ps_nm / t2)
    y[pl.OMEGA] = omega_rad_s
    return prm, y


def test_air_mass_is_constant_with_valves_closed(default_config):
    prm, y = _holding_state(default_config, omega_rad_s=1.5)
    plant = Plant(prm, y, PLANT_STEP_S, 0.001)
    masses = plant.y[[pl.M1, pl.M2]].copy()
    pressures = plant.y[[pl.P1, pl.P2]].copy()
    plant.advance(CLOSED, 0.2)
    assert not np.allclose(plant.y[[pl.P1, pl.P2]], pressures)  # it moved and compressed
    assert np.array_equal(plant.y[[pl.M1, pl.M2]], masses)


def _closed_energy(prm, y0, y):
    """1/2 D w^2 + M_g (1 - cos th) + int_0^th T(s) ds, T from P V^n = const (2.13)."""
    atm = prm.pneu.atm_pa * 1e-5
    n = prm.pneu.n
    th0 = y0[pl.THETA]
    v10 = muscle_geometry(th0, prm.joint, 1)[3]
    v20 = muscle_geometry(th0, prm.joint, 2)[3]
    p10, p20 = y0[pl.P1] * 1e-5 - atm, y0[pl.P2] * 1e-5 - atm

    def torque(s):
        _, t1, _, v1, _ = muscle_geometry(s, prm.joint, 1)
        _, t2, _, v2, _ = muscle_geometry(s, prm.joint, 2)
        return closed_muscle_pressure_bar(p10, v10, v1, n, atm) * t1 - closed_muscle_pressure_bar(p20, v20, v2, n, atm) * t2

    from scipy.integrate import quad  # here: scipy.integrate costs every test worker ~0.8 s to import

    th = y[pl.THETA]
    spring = quad(torque, 0.0, th, epsabs=1e-13, epsrel=1e-13)[0]
    return 0.5 * prm.inertia_kgm2 * y[pl.OMEGA] ** 2 + prm.gravity_moment_nm * (1 - math.cos(th)) + spring


def test_frictionless_closed_oscillation_conserves_energy_over_10_s(default_config):
    prm, y0 = _holding_state(default_config, omega_rad_s=1.5)
    plant = Plant(prm, y0, PLANT_STEP_S, 0.001)
    e0 = _closed_energy(prm, y0, plant.y)
    worst = 0.0
    amplitude = 0.0
    for _ in range(100):
        plant.advance(CLOSED, 0.1)
        amplitude = max(amplitude, abs(plant.y[pl.THETA]))
        worst = max(worst, abs(_closed_energy(prm, y0, plant.y) - e0) / e0)
    assert plant.t_s == pytest.approx(10.0)
    assert amplitude > math.radians(3)  # a real oscillation, not a pendulum at rest
    assert worst < 1e-6


def _rk4_vs_dop853(prm, y0, signals, duration_s):
    from scipy.integrate import solve_ivp  # see _closed_energy

    plant = Plant(prm, y0, PLANT_STEP_S, 0.0)
    plant.advance(signals, duration_s)

    def rhs(_t, y):
        dy = np.zeros_like(y)
        plant_rhs(y, signals, prm, dy)
        return dy

    ref = solve_ivp(rhs, (0.0, duration_s), y0, method="DOP853", rtol=1e-10, atol=1e-12)
    assert ref.success
    return plant.y, ref.y[:, -1]


def test_rk4_agrees_with_dop853_with_valves_closed(default_config):
    prm, y0 = _holding_state(default_config, theta_rad=math.radians(5), ps_nm=16.0)
    ours, ref = _rk4_vs_dop853(prm, y0, CLOSED, 1.0)
    assert abs(ours[pl.THETA] - ref[pl.THETA]) < 1e-4


def test_rk4_agrees_with_dop853_with_valves_open(default_config):
    prm, y0 = _holding_state(default_config, ps_nm=20.0)
    signals = np.array([1, 0, 0, 0, 0, 0, 1, 0], dtype=np.int64)  # fill muscle 1, vent muscle 2
    ours, ref = _rk4_vs_dop853(prm, y0, signals, 0.3)
    assert abs(ours[pl.THETA] - y0[pl.THETA]) > math.radians(5)  # the valves really drove it
    assert abs(ours[pl.THETA] - ref[pl.THETA]) < 1e-4
    assert ours[pl.P1] == pytest.approx(ref[pl.P1], rel=1e-5)


VENT = np.array([0, 0, 1, 1, 0, 0, 1, 1], dtype=np.int64)  # the safe state: every exhaust open


def test_vented_muscles_return_within_5_mbar_of_atmospheric_within_1_s(default_config):
    """SPEC §5 (a valve passes air both ways): vented during a swing, each muscle is pushed
    below the atmosphere as it expands; air drawn back in through the exhausts brings it to
    within 5 mbar of atmospheric within 1 s and keeps it there."""
    prm, y0 = _holding_state(default_config, omega_rad_s=1.5, ps_nm=20.0)
    atm = prm.pneu.atm_pa
    plant = Plant(prm, y0, PLANT_STEP_S, 0.001)
    plant.advance(VENT, 1.0)
    worst = 0.0
    for _ in range(100):  # the next second, the pendulum still swinging
        plant.advance(VENT, 0.01)
        worst = max(worst, float(np.max(np.abs(plant.y[[pl.P1, pl.P2]] - atm))))
    assert worst < 500.0
    assert plant.y[pl.AIR_DRAWN1] > 0.0 and plant.y[pl.AIR_DRAWN2] > 0.0


def test_air_drawn_in_through_an_exhaust_is_neither_air_in_nor_air_out(default_config):
    """A muscle held below the atmosphere with one exhaust pair open fills from it at T_atm:
    the mass rises by exactly the drawn-in air, nothing is counted as air in, air out or exergy."""
    prm, y0 = _holding_state(default_config, ps_nm=20.0)
    volume = muscle_geometry(0.0, prm.joint, 1)[3]
    y0[pl.P1] = 0.8e5
    y0[pl.M1] = 0.8e5 * volume / (287.0 * 293.0)
    plant = Plant(prm, y0, PLANT_STEP_S, 0.0)
    plant.y[pl.OMEGA] = 0.0
    signals = np.array([0, 0, 1, 0, 0, 0, 0, 0], dtype=np.int64)
    plant.advance(signals, 0.005)  # short: the pendulum barely moves
    y = plant.y
    assert y[pl.P1] > 0.8e5
    assert y[pl.M1] - y0[pl.M1] == pytest.approx(y[pl.AIR_DRAWN1], rel=1e-9)
    assert y[pl.AIR_IN1] == 0.0 and y[pl.AIR_EX1] == 0.0 and y[pl.EXERGY_EX1] == 0.0


@pytest.mark.parametrize("angle_rad", [-2.8, -0.6, 0.0, 0.3, 1.4, 3.1])
@pytest.mark.parametrize("delta_rad", [-0.01, -1.3e-3, -2e-7, 0.0, 4e-5, 9e-4, 0.01, 0.02, -0.5])
def test_a_stage_angle_has_the_sine_and_cosine_of_the_library_to_an_ulp(angle_rad, delta_rad):
    # RK4's stages rotate the step's sin/cos by h*omega instead of calling sincos (SPEC §1 theta);
    # the largest |delta| take the library's functions, which must join without a seam.
    sin_t, cos_t = pl.sin_cos_after(angle_rad, math.sin(angle_rad), math.cos(angle_rad), delta_rad)
    assert sin_t == pytest.approx(math.sin(angle_rad + delta_rad), abs=4.5e-16)
    assert cos_t == pytest.approx(math.cos(angle_rad + delta_rad), abs=4.5e-16)


def test_the_sine_and_cosine_carried_through_a_controller_period_stay_within_ten_ulps(default_config):
    # `advance` calls sincos once per period and rotates it along its 40 RK4 steps: a fast swing
    # (1000 deg/s, valves driving it) must not let the carried values drift from theta's own.
    prm, y = _holding_state(default_config, theta_rad=math.radians(-20), omega_rad_s=math.radians(1000))
    counts = pl.valve_counts(np.array([1, 1, 0, 0, 0, 0, 1, 1], dtype=np.int64), prm)
    sin_t, cos_t = math.sin(y[pl.THETA]), math.cos(y[pl.THETA])
    theta_0 = y[pl.THETA]
    for _ in range(40):
        sin_t, cos_t = pl.rk4_step(y, sin_t, cos_t, counts, prm, PLANT_STEP_S)
    assert abs(y[pl.THETA] - theta_0) > math.radians(1)  # it really swung
    assert sin_t == pytest.approx(math.sin(y[pl.THETA]), abs=10 * 2.2e-16)
    assert cos_t == pytest.approx(math.cos(y[pl.THETA]), abs=10 * 2.2e-16)
