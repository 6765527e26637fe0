"""The one executor (server/control/executor.py): every program on the rig obeys the same timing
and safety rules as a run. Late ticks and stalls are forced on a clock the test drives
(tests/clocks.py), so the outcome is the code's, never the host's:

- on the card's policy, late ticks during a valve test, a leak test and a rig-check step trip
  the rig under `loop.overrun_trip`, exactly as during a run, and leave it safe;
- the watchdog trips a stalled program of every kind;
- an e-stop during each kind of program ends it safe and is stored as an event of its run;
- nothing but the executor calls the guarded rig's measure and apply (an AST check).
"""

from __future__ import annotations

import ast
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from clocks import ManualClock
from test_rt_loop import CardPlant, LateRig

from hardware.calibration import nominal_calibration
from hardware.channel_map import load_channel_map
from hardware.interlock import Interlock, InterlockLimits
from hardware.rig_io import RigIO
from hardware.sim_rig import SimRig
from ppam_core.config import load_config
from ppam_core.params import resolve
from ppam_core.records import COL
from server.control.errors import ProcedureTripped
from server.control.executor import Executor
from server.control.plans import LeakTestPlan, ValveTestPlan
from server.control.rig_check import check_valve
from server.control.rig_service import RigService, overrun_trip
from server.control.rt_loop import Heartbeat, Watchdog
from server.control.valve_test import run_leak_test, run_valve_test
from server.runs.storage import RunStore

SERVER = Path(__file__).resolve().parents[1] / "server"
SAFE_ROW = [0, 0, 1, 1, 0, 0, 1, 1]
CFG = load_config(sets=["loop.overrun_trip=7"])
RP = resolve(CFG)


def guarded(rig) -> RigIO:
    return RigIO(rig, Interlock(InterlockLimits(overrun_trip=overrun_trip(rig, CFG))), nominal_calibration(load_channel_map()))


PROCEDURES = {
    "valve test": lambda ex: run_valve_test(ex, RP, ValveTestPlan(muscle=1, signal="inlet_a"), 0.002, threading.Event()),
    "leak test": lambda ex: run_leak_test(ex, RP, LeakTestPlan(muscle=1, hold_s=1.0), 0.002, threading.Event()),
    "rig-check valve step": lambda ex: check_valve(ex, RP, "m1_inlet_a", 0.002),
}


def run_it(kind: str, ex: Executor):
    """The procedure's result, or the ProcedureTripped it raised (a rig-check step reports a failed check)."""
    try:
        return PROCEDURES[kind](ex)
    except ProcedureTripped as exc:
        return exc


@pytest.mark.parametrize("kind", list(PROCEDURES))
def test_late_ticks_on_the_card_trip_every_procedure_under_the_overrun_policy(kind: str) -> None:
    clock = ManualClock()
    rig = CardPlant(CFG, clock, late=range(60, 10**9), late_s=3 * 0.002)  # on time for 60 ticks, then all late
    io = guarded(rig)
    assert overrun_trip(rig, CFG) == 7
    out = run_it(kind, Executor(io, Heartbeat(clock)))
    rec = io.interlock.trip_record
    assert rec is not None and rec.reason == "overrun" and rec.detail == {"misses": 7, "window_ticks": 250}
    outcome = out.outcome if isinstance(out, ProcedureTripped) else out[1]
    assert outcome.end == "tripped" and outcome.ticks == 60 + 8  # the 7th late tick latches, the next writes safe
    assert outcome.loop["missed"] == 8
    assert outcome.records[-1, COL["m1_inlet_a"]:].tolist() == SAFE_ROW
    assert rig.supply is False and rig.vent is True


@pytest.mark.parametrize("kind", list(PROCEDURES))
def test_the_simulated_rig_counts_late_procedure_ticks_and_never_trips_on_them(kind: str) -> None:
    clock = ManualClock()
    rig = LateRig(CFG, clock, late=range(0, 10**9), late_s=3 * 0.002)
    io = guarded(rig)
    out = run_it(kind, Executor(io, Heartbeat(clock)))
    assert not isinstance(out, ProcedureTripped) and not io.interlock.tripped
    loop = out["loop"] if isinstance(out, dict) else out[1].loop
    assert loop["missed"] == loop["ticks"] > 50


@pytest.mark.parametrize("kind", list(PROCEDURES))
@pytest.mark.parametrize("rig_class", [LateRig, CardPlant], ids=["simulated rig", "card policy"])
def test_the_watchdog_trips_a_stalled_procedure_and_makes_the_rig_safe(kind: str, rig_class) -> None:
    clock = ManualClock()
    looks = []
    rig = rig_class(CFG, clock, late=range(40, 41), late_s=1.2, during_read=lambda: looks.append(dog.check()))
    io = guarded(rig)
    hb = Heartbeat(clock)
    dog = Watchdog(hb, io.interlock, rig)  # not started: the test makes its look while the read hangs
    run_it(kind, Executor(io, hb))
    assert looks == [True]
    assert io.interlock.trip_record.reason == "watchdog"
    assert rig.supply is False and rig.vent is True


def test_the_watchdog_trips_a_stalled_calibration_hold(tmp_path: Path) -> None:
    """A calibration hold keeps reading through a trip (read-only): the trip is still the watchdog's."""
    clock = ManualClock()
    looks = []
    rig = LateRig(CFG, clock, late=range(10, 11), late_s=1.2, during_read=lambda: looks.append(svc.watchdog.check()))
    svc = RigService(rig, tmp_path, clock=clock)  # not started: the test calls the hold itself
    try:
        svc._calibration_hold(CFG, RP, 20, 2.0)
        assert looks == [True] and svc.interlock.trip_record.reason == "watchdog"
    finally:
        svc.writer.close()
        svc._latch_io.shutdown(wait=True)
        if svc._owner is not None:
            svc._owner.release()


class SlowRig(SimRig):
    """Each read takes a moment of real time, so a test can press the e-stop mid-procedure."""

    def read(self):
        time.sleep(0.0005)
        return super().read()


@pytest.mark.parametrize("kind", ["valve_test", "leak_test", "rig_check", "calibration"])
def test_an_estop_during_each_kind_of_program_ends_it_safe_and_is_an_event_of_its_run(kind: str,
                                                                                       tmp_path: Path) -> None:
    rig = SlowRig(CFG)
    svc = RigService(rig, tmp_path).start()
    calls = {
        "valve_test": lambda: svc.valve_test(1, "exhaust_a", pulses=20, config=CFG),
        "leak_test": lambda: svc.leak_test(muscle=1, hold_s=10.0, config=CFG),
        "rig_check": lambda: svc.rig_check("valve", "m1_exhaust_a", config=CFG),
        "calibration": lambda: svc.calibration_point(2.0, samples=150),
    }
    answer: list = []
    worker = threading.Thread(target=lambda: answer.append(_outcome(calls[kind])))
    try:
        worker.start()
        deadline = time.monotonic() + 30
        while svc.activity is None or svc.heartbeat.tick < 40:  # well into the procedure
            assert time.monotonic() < deadline, "the procedure did not start"
            time.sleep(0.005)
        svc.estop(source="tester")
        worker.join(60)
        assert rig.supply is False and rig.vent is True
        assert svc.interlock.trip_record.reason == "estop"
    finally:
        svc.shutdown()
    store = RunStore.in_dir(tmp_path, readonly=True)
    try:
        runs = [r for r in store.list_runs(10) if (r.summary or {}).get("kind") == kind]
        assert runs, f"no stored {kind} run"
        run = runs[0]
        events = store.events(run.id)
        trips = [e for e in events if e.kind == "trip"]
        if kind != "calibration":  # a calibration hold reads through a trip: it completes, its volts useless
            assert run.status == "aborted" and run.stop["reason"] == "estop"
            assert trips and trips[0].detail["reason"] == "estop" and trips[0].detail["source"] == "tester"
            rows = store.read_samples(run.id)
            assert rows[-1, COL["m1_inlet_a"]:].tolist() == SAFE_ROW
        assert run.loop["ticks"] == store.sample_count(run.id)
    finally:
        store.close()
    if kind == "rig_check":
        assert answer and not answer[0][0]["pass"] and "estop" in answer[0][0]["detail"]
    elif kind != "calibration":
        assert answer and isinstance(answer[0], ProcedureTripped)


def _outcome(call):
    try:
        return call()
    except ProcedureTripped as exc:
        return exc


def test_nothing_but_the_executor_calls_the_guarded_rigs_measure_and_apply_or_the_rigs_read_and_write() -> None:
    offenders = []
    for path in SERVER.rglob("*.py"):
        if path.name == "executor.py" and path.parent.name == "control":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            owner = ast.unparse(node.func.value)
            name = node.func.attr
            if (name in ("measure", "apply") and owner.split(".")[-1] == "io") or \
                    (name in ("read", "write") and owner.split(".")[-1] == "rig"):
                offenders.append(f"{path.relative_to(SERVER.parent)}:{node.lineno}: {owner}.{name}()")
    assert offenders == []


def test_a_procedure_stored_as_a_run_keeps_its_rows_extras_and_loop(tmp_path: Path) -> None:
    svc = RigService(SimRig(CFG), tmp_path).start()
    try:
        result = svc.leak_test(muscle=1, hold_s=0.5, config=CFG)
    finally:
        svc.shutdown()
    store = RunStore.in_dir(tmp_path, readonly=True)
    try:
        run = store.get_run(result["run_id"])
        assert run.status == "done" and run.summary["kind"] == "leak_test"
        assert run.summary["leak_test"]["pass"] == result["pass"]
        assert run.loop["ticks"] == result["loop"]["ticks"] == store.sample_count(run.id)
        extras = store.read_extras(run.id)
        assert np.isfinite(extras.lateness_s).all()
    finally:
        store.close()


def test_a_programs_missed_deadlines_are_its_own_not_the_previous_programs() -> None:
    """Each program counts its ticks from 0: the misses of a run just ended must not fill the next
    procedure's overrun window."""
    clock = ManualClock()
    rig = CardPlant(CFG, clock, late=range(0, 10**9), late_s=3 * 0.002)
    io = guarded(rig)
    for tick in range(900, 906):  # 6 misses late in an earlier run: one short of loop.overrun_trip = 7
        io.interlock.note_overrun(tick)
    rig.late = range(10, 11)  # the procedure itself: one late tick
    out = run_it("leak test", Executor(io, Heartbeat(clock)))
    assert not isinstance(out, ProcedureTripped) and not io.interlock.tripped
    assert out["loop"]["missed"] == 1
