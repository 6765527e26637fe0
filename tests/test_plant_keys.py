"""The plant keys of a weak valve and a leak: model.pneumatics.valve_c_scale, leak_c."""

from __future__ import annotations

import numpy as np
import pytest

from ppam_core import plant as pl
from ppam_core.config import load_config
from ppam_core.joint import muscle_geometry
from ppam_core.params import plant_params

STEP_S = 50e-6


def _pressure_rate_pa_s(sets: list[str], signals: list[int], p_gauge_bar: float) -> float:
    """dp1/dt of muscle 1 over 0.5 ms from rest at theta = 0, the pendulum barely moving."""
    prm = plant_params(load_config(None, sets))
    plant = pl.Plant(prm, pl.initial_state(prm, 0.0, p_gauge_bar, p_gauge_bar), STEP_S, 0.0)
    p0 = plant.y[pl.P1]
    plant.advance(np.array(signals), 0.0005)
    return (plant.y[pl.P1] - p0) / 0.0005


def test_a_weak_inlet_fills_in_proportion_to_its_conductance():
    inlet_a = [1, 0, 0, 0, 0, 0, 0, 0]
    full = _pressure_rate_pa_s([], inlet_a, 0.5)
    weak = _pressure_rate_pa_s(["model.pneumatics.valve_c_scale=[0.6,1,1,1,1,1,1,1]"], inlet_a, 0.5)
    # (3.18) is linear in C and (3.17) linear in the mass flow
    assert weak == pytest.approx(0.6 * full, rel=2e-3)


def test_a_leak_empties_a_closed_muscle_at_the_choked_iso_6358_rate():
    # hand calculation: 2 Std.l/min/bar = 2e-3 / 60 / 1e5 m^3/(s Pa); at 4 bar abs the outflow to
    # 1 bar is choked (1/4 < b = 0.3): m = C P rho0 (air at 293 K), dp/dt = -n r T m / V (3.17)
    c = 2e-3 / 60 / 1e5
    p_abs = 4e5
    m_dot = c * p_abs * 1.185
    prm = plant_params(load_config())
    volume = muscle_geometry(0.0, prm.joint, 1)[3]
    expected = -1.4 * 287.0 * 293.0 * m_dot / volume
    rate = _pressure_rate_pa_s(["model.pneumatics.leak_c=[2,0]"], [0] * 8, 3.0)
    assert rate == pytest.approx(expected, rel=0.01)
    assert abs(_pressure_rate_pa_s([], [0] * 8, 3.0)) < 1e-3 * abs(expected)  # no leak: closed stays closed
