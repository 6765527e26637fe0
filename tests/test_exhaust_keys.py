"""The exhaust keys: model.pneumatics.exhaust_silencer_c (a conductance in series with each
muscle's exhausts, L742-747) and exhaust_valves_per_muscle (the thesis's remedy, L1457)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_plant_keys import _pressure_rate_pa_s as _rate

from ppam_core.config import load_config
from ppam_core.iso6358 import through_series_conductance
from ppam_core.params import plant_params
from ppam_core.plant import PlantParams
from ppam_core.simulate import simulate

STEP_S = 50e-6
EXHAUSTS_1 = [0, 0, 1, 1, 0, 0, 0, 0]  # muscle 1's two exhaust signals: its 4 outlet valves
INLETS_1 = [1, 1, 0, 0, 0, 0, 0, 0]


def test_series_conductances_combine_by_the_inverse_squares():
    # 4 valves of 25 (100 in parallel) and a silencer of 100: 1/C^2 = 1/100^2 + 1/100^2
    assert through_series_conductance(4.0, 25.0 / 100.0) * 25.0 == pytest.approx(100.0 / math.sqrt(2.0))
    assert through_series_conductance(4.0, 0.0) == 4.0


def test_a_silencer_slows_exhausting_as_its_series_conductance_says():
    free = _rate([], EXHAUSTS_1, 3.0)
    silenced = _rate(["model.pneumatics.exhaust_silencer_c=100"], EXHAUSTS_1, 3.0)
    # choked at 4 bar abs: the flow is linear in C, so the rate scales with C_total / (4 C)
    assert silenced == pytest.approx(free / math.sqrt(2.0), rel=2e-3)
    # the same as weaker exhaust valves of that total conductance
    scale = 1.0 / math.sqrt(2.0)
    weak = _rate([f"model.pneumatics.valve_c_scale=[1,1,{scale},{scale},1,1,1,1]"], EXHAUSTS_1, 3.0)
    assert silenced == pytest.approx(weak, rel=1e-9)


def test_a_silencer_leaves_inlets_and_leaks_alone():
    assert _rate(["model.pneumatics.exhaust_silencer_c=50"], INLETS_1, 1.0) == _rate([], INLETS_1, 1.0)
    leak = ["model.pneumatics.leak_c=[2,0]"]
    assert _rate([*leak, "model.pneumatics.exhaust_silencer_c=50"], [0] * 8, 3.0) == _rate(leak, [0] * 8, 3.0)


def test_more_outlet_valves_exhaust_in_proportion_and_leave_inlets_alone():
    four = _rate([], EXHAUSTS_1, 3.0)
    eight = _rate(["model.pneumatics.exhaust_valves_per_muscle=8"], EXHAUSTS_1, 3.0)
    assert eight == pytest.approx(2.0 * four, rel=2e-3)
    assert _rate(["model.pneumatics.exhaust_valves_per_muscle=8"], INLETS_1, 1.0) == _rate([], INLETS_1, 1.0)


def test_an_odd_outlet_valve_count_is_refused_by_name():
    with pytest.raises(ValueError, match="exhaust_valves_per_muscle"):
        load_config(None, ["model.pneumatics.exhaust_valves_per_muscle=5"])


def test_exhaust_defaults_leave_a_default_run_bit_for_bit():
    cfg = load_config(None, ["run.duration_s=2.5", "energy.start_s=1"])
    prm = plant_params(cfg)
    assert (prm.exhaust_valve_scale, prm.valve_over_silencer_c) == (1.0, 0.0)
    a, b = simulate(cfg), simulate(cfg, plant=PlantParams(*prm[:7]))
    assert np.array_equal(a.records, b.records) and a.energy == b.energy
    silenced = simulate(load_config(None, ["run.duration_s=2.5", "energy.start_s=1",
                                           "model.pneumatics.exhaust_silencer_c=60"]))
    assert silenced.energy != a.energy
