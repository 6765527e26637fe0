"""The compiled tick (ppam_core/tick.py, ppam_core/sim_plant.py): on the simulated rig a run's
tick makes at most two calls from Python into compiled kernels and, like a valve test's tick,
allocates nothing; the loop summary reports the calls; parameters bound once follow a gain
change and any layout of the parameter tuples. Counts, never durations: the ticks run on a
clock the test drives (tests/clocks.py)."""

from __future__ import annotations

import sys
import threading
import tracemalloc

import numpy as np
import pytest
from clocks import ManualClock
from numba.core.registry import CPUDispatcher

from hardware.calibration import nominal_calibration
from hardware.channel_map import load_channel_map
from hardware.interlock import Interlock, InterlockLimits
from hardware.rig_io import RigIO
from hardware.sim_rig import SimRig
from ppam_core.config import load_config
from ppam_core.controller import Controller, controller_step
from ppam_core.flat import flatten, unflattener
from ppam_core.params import resolve
from ppam_core.records import COL, COLUMNS
from ppam_core.valve_model import fill_joint_torque_nm
from server.control import executor as executor_module
from server.control.executor import Executor
from server.control.plans import ValveTestPlan
from server.control.programs import ExperimentProgram, run_experiment
from server.control.rt_loop import Heartbeat
from server.control.valve_test import run_valve_test
from server.runs.channels import RowTelemetry, telemetry_in_units

CFG = load_config(sets=["run.duration_s=3", "energy.start_s=0.5"])
RP = resolve(CFG)
FIRST, LAST = 300, 1300  # 1000 ticks, after the small ints (a tick number up to 256 is never allocated)
STACK_FRAMES = 40  # deep enough to reach the executor's run from anything a tick calls


class MarkingRig(SimRig):
    """The simulated rig that calls `at(tick)` at the start of the reads FIRST and LAST."""

    def __init__(self, cfg, at):
        super().__init__(cfg)
        self.at, self.reads = at, 0

    def read(self):
        if self.reads in (FIRST, LAST):
            self.at(self.reads)
        self.reads += 1
        return super().read()


def guarded(rig) -> RigIO:
    return RigIO(rig, Interlock(InterlockLimits(overrun_trip=None)), nominal_calibration(load_channel_map()))


def a_run(rig) -> dict:
    program = ExperimentProgram(Controller(RP.controller), RP, LAST + 200, run_id=1)
    outcome = Executor(guarded(rig), Heartbeat(ManualClock())).run(program, on_chunk=lambda *chunk: None,
                                                                   on_telemetry=lambda msg: None)
    assert outcome.end == "completed"
    return outcome.loop


def a_valve_test(rig) -> dict:
    plan = ValveTestPlan(muscle=1, signal="inlet_a", pulses=8, pulse_s=0.01, gap_s=0.3)  # ~1400 ticks
    result = run_valve_test(Executor(guarded(rig), Heartbeat(ManualClock())), RP, plan, 0.002, threading.Event())
    assert result["loop"]["ticks"] > LAST
    return result["loop"]


def blocks_allocated_between_the_marks(procedure) -> int:
    """Memory blocks allocated by the loop (the executor's run on the stack) from read FIRST to
    read LAST and still held at LAST, but for the snapshots' own. Threads that earlier tests of
    the worker left running (a Dask offload thread, a progress monitor) allocate meanwhile too:
    tracemalloc sees every thread, and only the stack tells them apart."""
    snapshots = {}
    rig = MarkingRig(CFG, lambda tick: snapshots.__setitem__(tick, tracemalloc.take_snapshot()))
    tracemalloc.start(STACK_FRAMES)
    try:
        procedure(rig)
    finally:
        tracemalloc.stop()
    not_ours = [tracemalloc.Filter(True, executor_module.__file__, all_frames=True),
                tracemalloc.Filter(False, tracemalloc.__file__), tracemalloc.Filter(False, __file__)]
    grown = snapshots[LAST].filter_traces(not_ours).compare_to(snapshots[FIRST].filter_traces(not_ours), "lineno")
    return sum(d.count_diff for d in grown if d.count_diff > 0)


@pytest.mark.parametrize("procedure", [a_run, a_valve_test], ids=["run", "valve test"])
def test_1000_ticks_on_the_simulated_rig_allocate_nothing(procedure) -> None:
    """A tick that kept one object would hold 1000 more blocks at the second mark; the few the
    count may show are scalars alive at one mark and not the other (a counter past 256, a
    measurement's float), not one per tick."""
    assert blocks_allocated_between_the_marks(procedure) < 10


def kernel_codes() -> set[int]:
    """The ids of every loaded kernel's Python code (by id: a code object's hash may change)."""
    return {id(d.py_func.__code__) for mod in list(sys.modules.values()) if mod is not None
            for d in list(vars(mod).values()) if isinstance(d, CPUDispatcher)}


def test_a_run_tick_makes_at_most_two_calls_into_compiled_kernels_and_the_loop_reports_them() -> None:
    """numba reports each call from Python into a kernel to the profiler as a call of the
    kernel's Python code: counted from read FIRST to read LAST."""
    codes = kernel_codes()
    calls = {"on": False, "n": 0}

    def profile(frame, event, arg) -> None:
        if calls["on"] and event == "call" and id(frame.f_code) in codes:
            calls["n"] += 1

    def mark(tick: int) -> None:
        calls["on"] = tick == FIRST

    rig = MarkingRig(CFG, mark)
    sys.setprofile(profile)
    try:
        loop = a_run(rig)
    finally:
        sys.setprofile(None)
    per_tick = calls["n"] / (LAST - FIRST)
    assert per_tick <= 2
    assert loop["kernel_calls_per_tick"] == per_tick == 2  # the controller's tick and the plant's write


def test_the_loop_summary_has_compute_p50_beside_p99_and_the_calls_per_tick() -> None:
    loop = a_run(SimRig(CFG))
    assert {"compute_p50_s", "compute_p99_s", "kernel_calls_per_tick"} <= set(loop)
    assert "driver_calls_per_tick" not in loop  # no driver on the simulated rig
    assert 0.0 <= loop["compute_p50_s"] <= loop["compute_p99_s"] <= loop["compute_max_s"]


def test_a_runs_recorded_torque_is_the_records_formula_at_its_recorded_angle_and_pressures() -> None:
    """The compiled tick fills the torque per tick (before: per chunk, after the ticks)."""
    out = run_experiment(guarded(SimRig(CFG)), Controller(RP.controller), RP, 500, on_chunk=lambda *c: None)
    rows = out.records
    torque = np.empty(rows.shape[0])
    fill_joint_torque_nm(rows[:, COL["theta_rad"]], rows[:, COL["p1_bar"]], rows[:, COL["p2_bar"]], RP.plant.joint,
                         torque)
    assert np.allclose(rows[:, COL["torque_nm"]], torque, rtol=1e-12, atol=1e-12)


def test_gains_changed_during_a_run_reach_the_bound_parameters() -> None:
    controller = Controller(RP.controller)
    program = ExperimentProgram(controller, RP, 10)
    rows = np.zeros((10, len(COLUMNS)))
    program.start(rows, False)
    controller.set_gains(123.0, 4.5, 0.25)
    rebuilt = unflattener(RP.controller).py_func(program._binding.cp)
    assert (rebuilt.kp, rebuilt.kd, rebuilt.ki) == (123.0, 4.5, 0.25)
    assert rebuilt == controller.params


def test_flattening_follows_every_field_of_a_parameter_tuple_nested_at_any_depth() -> None:
    for params in (RP.controller, RP.plant, RP.plant.joint):
        assert unflattener(params).py_func(flatten(params)) == params
    flat = flatten(RP.controller)
    state, out, signals = np.zeros(9), np.zeros(7), np.zeros(8, dtype=np.int64)
    ref_state, ref_out, ref_signals = state.copy(), out.copy(), signals.copy()
    rebuild = unflattener(RP.controller)
    for k in range(50):
        controller_step(rebuild.py_func(flat), state, k * 0.002, 0.01 * k, 0.0, 2.0, 1.8, out, signals)
        controller_step(RP.controller, ref_state, k * 0.002, 0.01 * k, 0.0, 2.0, 1.8, ref_out, ref_signals)
    assert np.array_equal(out, ref_out) and np.array_equal(signals, ref_signals)


def test_a_run_sample_leaves_the_loop_as_its_row_and_arrives_in_display_units() -> None:
    import pickle

    row = np.arange(len(COLUMNS), dtype=float)
    row[COL["m1_inlet_a"]:] = [1, 0, 0, 0, 0, 0, 1, 1]
    msg = RowTelemetry(kind="telemetry", run_id=3, tick=10, t_s=0.0, row=row.tolist(), tripped=False)
    arrived = pickle.loads(pickle.dumps(msg))  # the rig process's telemetry queue pickles it
    assert type(arrived) is dict and "row" not in arrived
    assert arrived["theta_deg"] == pytest.approx(np.degrees(COL["theta_rad"]))
    assert arrived["p2_des_bar"] == COL["p2_des_bar"] and arrived["torque_nm"] == COL["torque_nm"]
    assert arrived["signals"] == [1, 0, 0, 0, 0, 0, 1, 1]
    assert telemetry_in_units({"kind": "telemetry", "theta_deg": 1.0}) == {"kind": "telemetry", "theta_deg": 1.0}
