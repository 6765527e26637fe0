"""Joint and muscle model against SPEC §§2-4."""

import math

import numpy as np
import pytest

from ppam_core.joint import attachment_points_m, closed_joint_stiffness, closed_muscle_pressure_bar, muscle_geometry
from ppam_core.pendulum import inertia_from_free_period_kgm2, mounted_mass_kg, pendulum_model

ANGLES = np.radians(np.linspace(-35.0, 35.0, 141))


def test_contraction_stays_within_7_3_and_35_1_percent_over_35_degrees(joint):
    eps = np.array([[muscle_geometry(th, joint, m)[0] for m in (1, 2)] for th in ANGLES])
    assert eps.min() == pytest.approx(7.3, abs=0.05)
    assert eps.max() == pytest.approx(35.1, abs=0.05)
    assert np.all((eps >= 5.0) & (eps <= 35.2))


def test_torque_functions_at_centre_are_15_37_nm_per_bar(joint):
    t1 = muscle_geometry(0.0, joint, 1)[1]
    t2 = muscle_geometry(0.0, joint, 2)[1]
    assert t1 == pytest.approx(15.37, abs=0.01)
    assert t2 == pytest.approx(t1, rel=1e-12)


def test_muscles_mirror_each_other(joint):
    for th in ANGLES:
        g1 = muscle_geometry(th, joint, 1)
        g2 = muscle_geometry(-th, joint, 2)
        assert g1[0] == pytest.approx(g2[0], rel=1e-12)
        assert g1[1] == pytest.approx(g2[1], rel=1e-12)
        assert g1[2] == pytest.approx(-g2[2], rel=1e-9, abs=1e-12)
        assert g1[3] == pytest.approx(g2[3], rel=1e-12)
        assert g1[4] == pytest.approx(-g2[4], rel=1e-9, abs=1e-15)


def test_muscle_1_lengthens_as_theta_grows_over_the_designed_range(joint):
    # The fits keep t_i and V_i monotonic over +-20 deg; towards 35 % contraction the volume
    # fit flattens (the muscle is fully bulged), so the signs are only promised there.
    for th in np.radians(np.linspace(-20.0, 20.0, 41)):
        _, _, dt1, _, dv1 = muscle_geometry(th, joint, 1)
        _, _, dt2, _, dv2 = muscle_geometry(th, joint, 2)
        assert dt1 > 0 and dv1 < 0 and dt2 < 0 and dv2 > 0


@pytest.mark.parametrize("index,name", [(2, "dt/dtheta"), (4, "dV/dtheta")])
def test_analytic_derivatives_match_numerical_to_1e_6(joint, index, name):
    h = 1e-5
    for th in ANGLES[::7]:
        for m in (1, 2):
            numeric = (muscle_geometry(th + h, joint, m)[index - 1] - muscle_geometry(th - h, joint, m)[index - 1]) / (2 * h)
            assert muscle_geometry(th, joint, m)[index] == pytest.approx(numeric, rel=1e-6), (name, th, m)


def test_closed_stiffness_2_16_is_the_derivative_of_the_closed_torque(joint):
    n, atm = 1.4, 1.0
    th0 = math.radians(3.0)
    _, t1, _, v10, _ = muscle_geometry(th0, joint, 1)
    _, t2, _, v20, _ = muscle_geometry(th0, joint, 2)
    p10, p20 = 20.0 / t1 + 0.2, 20.0 / t2 - 0.2

    def torque(th):
        _, a1, _, v1, _ = muscle_geometry(th, joint, 1)
        _, a2, _, v2, _ = muscle_geometry(th, joint, 2)
        return closed_muscle_pressure_bar(p10, v10, v1, n, atm) * a1 - closed_muscle_pressure_bar(p20, v20, v2, n, atm) * a2

    for th in (th0, th0 + 0.1, th0 - 0.2):
        h = 1e-5
        numeric = (torque(th + h) - torque(th - h)) / (2 * h)
        assert closed_joint_stiffness(th, joint, n, atm, p10, p20, v10, v20) == pytest.approx(numeric, rel=1e-6)


def test_pendulum_inertia_and_gravity_moment_match_spec(default_config):
    pm = pendulum_model(default_config.model.pendulum)
    assert pm.inertia_kgm2 == pytest.approx(1.0661, abs=5e-5)
    assert pm.gravity_moment_nm == pytest.approx(25.94, abs=0.005)


def test_default_disc_inventory_sums_to_m1(default_config):
    assert mounted_mass_kg(default_config.model.pendulum) == pytest.approx(5.327, abs=1e-9)


def test_inverted_pendulum_flips_gravity(default_config):
    cfg = default_config.model.pendulum.model_copy(update={"inverted": True})
    assert pendulum_model(cfg).gravity_moment_nm == pytest.approx(-25.94, abs=0.005)


def test_free_period_gives_back_the_inertia(default_config):
    pm = pendulum_model(default_config.model.pendulum)
    period = 2 * math.pi * math.sqrt(pm.inertia_kgm2 / pm.gravity_moment_nm)
    assert inertia_from_free_period_kgm2(period, pm.gravity_moment_nm) == pytest.approx(pm.inertia_kgm2, rel=1e-12)


def test_drawn_attachment_points_span_the_modelled_rod_lengths(joint):
    lc = joint.length_c1_m
    for th in ANGLES[::10]:
        b1, d1, b2, d2 = attachment_points_m(th, joint)
        for (b, d), m in (((b1, d1), 1), ((b2, d2), 2)):
            eps = muscle_geometry(th, joint, m)[0]
            length = math.dist(b, d)
            assert eps == pytest.approx(joint.eps_c_pct + (lc - length) / joint.l0_m * 100, rel=1e-12)


def test_the_volume_fit_and_its_slope_are_equation_2_3():
    # SPEC §2's coefficients, evaluated by numpy's polynomial class: the kernel's Estrin form
    # must be the same polynomial to rounding, and its slope the polynomial's derivative.
    from numpy.polynomial import Polynomial

    from ppam_core.muscle import volume_function, volume_function_slope

    fit = Polynomial([71728.0, 30080.0, -2386.3, 113.82, -2.6296, 0.02254])
    for eps_pct in (0.5, 5.0, 12.5, 20.0, 35.0, 41.0):
        assert volume_function(eps_pct) == pytest.approx(fit(eps_pct), rel=1e-14)
        assert volume_function_slope(eps_pct) == pytest.approx(fit.deriv()(eps_pct), rel=1e-13)
