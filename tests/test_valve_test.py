"""Valve and leak tests on the simulated rig against the ISO 6358 expectation."""

import threading

import pytest
from pydantic import ValidationError

from hardware.calibration import nominal_calibration
from hardware.channel_map import load_channel_map
from hardware.rig_io import RigIO
from hardware.sim_rig import SimRig
from ppam_core import plant as pl
from ppam_core.config import load_config
from ppam_core.iso6358 import valve_mass_flow_kg_s
from ppam_core.params import resolve
from ppam_core.plant import initial_state
from ppam_core.pneumatics import R_AIR, RHO0
from ppam_core.valve_model import apply_leak, expected_pressure_slope_pa_s, muscle_volume_m3
from server.control.errors import ProcedureRefused, ProcedureTripped
from server.control.executor import Executor
from server.control.plans import LeakTestPlan, ValveTestPlan
from server.control.rig_service import rig_interlock
from server.control.valve_test import check_valve_plan, run_leak_test, run_valve_test

CFG = load_config()
RP = resolve(CFG)


def sim_io():
    rig = SimRig(CFG)
    return rig, RigIO(rig, rig_interlock(rig, CFG), nominal_calibration(load_channel_map()))


def valve(io, muscle, signal, **plan):
    return run_valve_test(Executor(io), RP, ValveTestPlan(muscle=muscle, signal=signal, **plan), 0.002, threading.Event())


def test_expected_slope_is_n_r_t_mdot_over_v_for_a_closed_muscle_filling():
    pn = RP.plant.pneu
    v, _ = muscle_volume_m3(0.0, RP.plant.joint, 1)
    mdot = valve_mass_flow_kg_s(pn.supply_pa, 293.0, 2e5, pn.valve_c_m3_s_pa, pn.valve_b, RHO0)
    assert expected_pressure_slope_pa_s(RP.plant, 2e5, v, 0.0, 1.0, 0.0) == pytest.approx(pn.n * R_AIR * 293.0 * mdot / v)


def test_an_open_exhaust_on_a_muscle_below_the_atmosphere_fills_it_from_the_atmosphere():
    """SPEC §5: the atmosphere upstream at T_atm, the same ISO 6358 law (3.18) the other way."""
    pn = RP.plant.pneu
    v, _ = muscle_volume_m3(0.0, RP.plant.joint, 1)
    mdot = valve_mass_flow_kg_s(pn.atm_pa, 293.0, 0.8e5, pn.valve_c_m3_s_pa, pn.valve_b, RHO0)
    assert mdot > 0.0
    assert expected_pressure_slope_pa_s(RP.plant, 0.8e5, v, 0.0, 0.0, 2.0) == pytest.approx(pn.n * R_AIR * 293.0 * 2 * mdot / v)


def test_a_silencer_slows_the_expected_venting_like_the_plants_exhaust() -> None:
    """The valve test's expectation and the card's flow estimate go through the same outlet as the
    plant (plant.exhausts_through_silencer): with a silencer of the valve pair's conductance the
    pair vents like sqrt(1/2) of itself (1/C^2 = 1/(2C)^2 + 1/(2C)^2)."""
    from ppam_core.config import with_updates
    from ppam_core.params import resolve

    cfg = with_updates(CFG, {"model": {"pneumatics": {"exhaust_silencer_c": 2 * CFG.model.pneumatics.valve_c}}})
    quiet = resolve(cfg).plant
    v, _ = muscle_volume_m3(0.0, RP.plant.joint, 1)
    open_pair = expected_pressure_slope_pa_s(RP.plant, 2.5e5, v, 0.0, 0.0, 2.0)
    assert expected_pressure_slope_pa_s(quiet, 2.5e5, v, 0.0, 0.0, 2.0) == pytest.approx(open_pair / 2 ** 0.5)
    assert expected_pressure_slope_pa_s(quiet, 2.5e5, v, 0.0, 1.0, 0.0) == \
        expected_pressure_slope_pa_s(RP.plant, 2.5e5, v, 0.0, 1.0, 0.0)  # the inlets pass no silencer


@pytest.mark.parametrize("p_start_pa", [0.8e5, 1.5e5])
def test_a_leak_moves_a_muscle_towards_the_atmosphere_from_either_side(p_start_pa):
    y = initial_state(RP.plant, 0.0, 0.0, 0.0)
    v, _ = muscle_volume_m3(0.0, RP.plant.joint, 1)
    y[pl.P1] = p_start_pa
    y[pl.M1] = p_start_pa * v / (R_AIR * 293.0)
    c = RP.plant.pneu.valve_c_m3_s_pa * 0.2  # a large leak: a fifth of a valve
    gaps = []
    for _ in range(2000):
        apply_leak(y, RP.plant.pneu, RP.plant.joint, c, 0.0, 1e-3)
        gaps.append(abs(y[pl.P1] - RP.plant.pneu.atm_pa))
    assert gaps[-1] < 0.1 * abs(p_start_pa - RP.plant.pneu.atm_pa)
    assert all(b <= a for a, b in zip(gaps, gaps[1:], strict=False))  # monotone, never past it
    assert (y[pl.P1] - RP.plant.pneu.atm_pa) * (p_start_pa - RP.plant.pneu.atm_pa) >= 0.0


@pytest.mark.parametrize("muscle,signal", [(1, "inlet_a"), (2, "inlet_b"), (1, "exhaust_b"), (2, "exhaust_a")])
def test_a_healthy_valve_passes(muscle, signal):
    _, io = sim_io()
    r = valve(io, muscle, signal, pulses=3)
    assert r["pass"], r["ratio"]
    assert (r["pressure_slope_bar_s"] > 0) == signal.startswith("inlet")
    assert len(r["samples"]["t_s"]) == len(r["samples"]["p_bar_abs"]) > 0


def test_a_valve_that_does_not_open_fails():
    rig, io = sim_io()
    rig.faults.stuck_closed.add(1)  # muscle 1 inlet B
    r = valve(io, 1, "inlet_b", pulses=3)
    assert not r["pass"] and abs(r["pressure_slope_bar_s"]) < 0.3 * abs(r["expected_slope_bar_s"])


def test_a_test_that_would_pass_the_pressure_limit_is_refused_before_any_pulse():
    rig, io = sim_io()
    with pytest.raises(ProcedureRefused, match="would reach"):
        valve(io, 1, "inlet_a", pulses=20, pulse_s=0.05, start_bar_abs=3.5)
    assert rig.plant.t_s == 0.0  # nothing ran
    with pytest.raises(ProcedureRefused):
        check_valve_plan(RP, ValveTestPlan(muscle=1, signal="inlet_a", start_bar_abs=4.0), 0.0)


def test_a_procedure_on_a_tripped_rig_is_refused_naming_the_trip_and_opens_no_valve():
    rig, io = sim_io()
    io.interlock.trip("sensor_range", volts=[0.1, 1.5])
    for run in (lambda: valve(io, 1, "inlet_a"),
                lambda: run_leak_test(Executor(io), RP, LeakTestPlan(muscle=1), 0.002, threading.Event())):
        with pytest.raises(ProcedureTripped, match=r"^interlock tripped \(sensor_range\): reset first$"):
            run()
    assert rig.plant.t_s == 0.0  # no tick ran


@pytest.mark.parametrize("bad", [{"muscle": 3}, {"muscle": True}, {"muscle": 1.0}, {"pulses": 21}, {"pulses": True},
                                 {"signal": "exhaust_c"}, {"start_bar_abs": 4.2}])
def test_a_plan_outside_its_ranges_or_of_the_wrong_type_is_refused_naming_the_field(bad):
    plan = {"muscle": 1, "signal": "inlet_a", **bad}
    with pytest.raises(ValidationError) as exc:
        ValveTestPlan(**plan)
    assert next(iter(bad)) in str(exc.value)


def test_leak_test_passes_a_tight_rig_and_finds_a_leak():
    rig, io = sim_io()
    plan = LeakTestPlan(hold_s=1.0)
    tight = run_leak_test(Executor(io), RP, plan, 0.002, threading.Event())
    assert tight["pass"]
    rig.faults.leak_c_std_l_min_bar = [0.0, 0.5]
    leaky = run_leak_test(Executor(io), RP, plan, 0.002, threading.Event())
    assert not leaky["pass"] and leaky["muscle1"]["pass"] and not leaky["muscle2"]["pass"]
    assert leaky["muscle2"]["decay_bar_s"] > 3 * plan.tolerance_bar_s
