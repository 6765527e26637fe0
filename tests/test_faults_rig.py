"""Faults on the simulated rig during a run, through the whole RigService (loop thread,
idle monitor, interlock, store): each fault is injected at a fixed tick from inside the loop
(the telemetry callback runs on the loop thread), so when it strikes is deterministic, and every
figure is read back from the stored samples and events (real SQLite file in tmp_path).

After every trip: the run is `aborted`, the trip is an event of the run (kind "trip", detail
with the reason), the last stored valve signals are the safe state (inlets closed, exhausts
open), the rig is left with supply closed and vent open, the state stays latched while the
fault is gone until reset, and a new run or a valve test is refused until then.
"""

from __future__ import annotations

import math
import threading
import time
from concurrent.futures import Future

import numpy as np
import pytest

from hardware.interlock import TRIP_PRESSURE_BAR_ABS
from hardware.sim_rig import SimRig, SimRigFaults
from ppam_core.config import build_config
from ppam_core.params import resolve
from ppam_core.records import COL, COLUMNS
from ppam_core.signals import SAFE_SIGNALS
from server.control.errors import Refused
from server.control.rig_client import wait_for
from server.control.rig_service import RigService
from server.runs.storage import RunStore

SIG = slice(COL["m1_inlet_a"], COL["m1_inlet_a"] + 8)
RUN = {"run": {"duration_s": 2.0}, "energy": {"start_s": 1.0}}
INJECT_TICK = 100  # 0.2 s into a 2 ms run
ATM_BAR = resolve(build_config(RUN)).plant.pneu.atm_pa * 1e-5


class FaultyRig:
    """A RigService on a SimRig whose faults are set on the loop thread at a given tick."""

    def __init__(self, data_dir):
        self.rig = SimRig()
        self._pending: dict[int, object] = {}
        self.svc = RigService(self.rig, data_dir, emit=self._emit).start()
        self.store = RunStore.in_dir(data_dir, readonly=True)

    def _emit(self, msg: dict) -> None:
        if msg.get("kind") == "telemetry" and msg.get("run_id") is not None:
            action = self._pending.pop(msg.get("tick"), None)
            if action is not None:
                action(self.rig.faults)

    def run_with_fault(self, action, at_tick: int = INJECT_TICK, config: dict | None = None) -> tuple:
        """Start a run, apply `action(faults)` after `at_tick` ticks; returns (record, rows, events)."""
        self._pending[at_tick] = action
        run_id = self.svc.start_run(config or RUN)
        rec = self.svc.wait_run(run_id, timeout=30)
        return rec, self.store.read_samples(run_id), self.store.events(run_id)

    def clear_faults(self) -> None:
        self.rig.faults = SimRigFaults()


@pytest.fixture
def faulty(tmp_path):
    f = FaultyRig(tmp_path)
    yield f
    f.svc.shutdown()


def assert_tripped_safe_and_latched(f: FaultyRig, rec: dict, rows: np.ndarray, events: list, reason: str) -> dict:
    """The common end of every trip; returns the trip event's detail."""
    assert rec["status"] == "aborted" and rec["stop"]["exit_status"] == "aborted"
    trips = [e for e in events if e.kind == "trip"]
    assert len(trips) == 1 and trips[0].detail["reason"] == reason, [(e.kind, e.detail) for e in events]
    assert trips[0].t_s == pytest.approx(rows.shape[0] * rec["config"]["controller"]["sample_time_s"])
    assert rows[-1, SIG].tolist() == list(SAFE_SIGNALS)  # the trip tick wrote the safe state
    assert f.svc.state == "tripped" and f.rig.supply is False and f.rig.vent is True
    f.clear_faults()
    time.sleep(0.2)  # ten idle ticks with the fault gone: still latched, still safe
    assert f.svc.state == "tripped" and f.svc.io.out.tolist() == list(SAFE_SIGNALS)
    with pytest.raises(Refused, match="reset first"):
        f.svc.start_run(RUN)
    with pytest.raises(Refused, match="reset first"):
        f.svc.valve_test(1, "inlet_a")
    f.svc.reset()
    assert f.svc.state == "idle"
    return trips[0].detail


def measured_bar_abs(rows: np.ndarray) -> np.ndarray:
    """What the interlock saw: the stored gauge pressures plus the atmosphere, (ticks, 2)."""
    return rows[:, [COL["p1_bar"], COL["p2_bar"]]] + ATM_BAR


def test_stuck_open_inlet_trips_on_the_tick_the_measured_pressure_crosses_4_5_bar_abs(faulty):
    def stuck(faults):
        # muscle 1's inlet A stuck open with its exhaust path blocked: the controller cannot
        # relieve it (an inlet stuck open alone is held below 3 bar by the exhausts)
        faults.stuck_closed = {2, 3}
        faults.stuck_open = {0}

    rec, rows, events = faulty.run_with_fault(stuck)
    p = measured_bar_abs(rows)
    over = np.flatnonzero(p.max(axis=1) >= TRIP_PRESSURE_BAR_ABS)
    assert over.size, "the pressure never reached the trip level"
    trip_tick = rows.shape[0] - 1  # the loop ends on the tick that tripped
    print(f"FIGURE stuck_inlet fault_tick={INJECT_TICK} first_tick_over={over[0]} trip_tick={trip_tick} "
          f"p_trip={p[trip_tick].max():.4f} p_before={p[trip_tick - 1].max():.4f}")
    assert trip_tick - over[0] <= 1  # the figure in docs/reliability.md (measured: 0 ticks)
    assert over[0] > INJECT_TICK  # it tripped on the pressure, not before the fault
    detail = assert_tripped_safe_and_latched(faulty, rec, rows, events, "overpressure")
    assert detail["p1_bar_abs"] == pytest.approx(p[trip_tick, 0], abs=1e-9)
    assert detail["limit_bar_abs"] == TRIP_PRESSURE_BAR_ABS
    # after reset, with the valves repaired, the next experiment runs to the end
    rec2, rows2, _ = faulty.run_with_fault(lambda faults: None, config={"run": {"duration_s": 0.6},
                                                                         "energy": {"start_s": 0.3}})
    assert rec2["status"] == "done" and rows2.shape == (300, len(COLUMNS))


def test_open_wire_pressure_sensor_trips_on_its_first_sample(faulty):
    def cut(faults):
        faults.open_wire = {2}

    rec, rows, events = faulty.run_with_fault(cut)
    cal = faulty.svc.calibration.muscle2
    volts = cal.offset_v + cal.sensitivity_v_per_bar * measured_bar_abs(rows)[:, 1]
    lo, hi = faulty.svc.interlock.limits.valid_volts[1]
    bad = np.flatnonzero((volts < lo) | (volts > hi))
    assert bad.tolist() == [rows.shape[0] - 1] and bad[0] == INJECT_TICK  # tripped on the first bad sample
    with pytest.raises(Refused, match="electrical range"):  # the wire is still cut
        faulty.svc.reset()
    detail = assert_tripped_safe_and_latched(faulty, rec, rows, events, "sensor_range")
    assert detail["volts"][1] < lo


def test_encoder_jump_trips_on_the_tick_it_happens(faulty):
    def jump(faults):
        faults.encoder_offset_counts = 200  # 17.6 deg in one 2 ms tick: 154 rad/s

    rec, rows, events = faulty.run_with_fault(jump)
    steps = np.abs(np.diff(rows[:, COL["theta_rad"]]))
    rad_per_count = 2 * math.pi / 4096
    assert rows.shape[0] - 1 == INJECT_TICK
    assert steps[-1] / rad_per_count == pytest.approx(200, abs=45)  # the jump plus the joint's own motion
    assert steps[:-1].max() / rad_per_count < 10  # before it: a few counts per tick
    detail = assert_tripped_safe_and_latched(faulty, rec, rows, events, "encoder_jump")
    assert detail["step_counts"] > detail["limit_counts"] and detail["max_joint_speed_rad_s"] == 25.0


def test_estop_input_trips_and_reset_is_refused_while_it_is_held(faulty):
    def press(faults):
        faults.estop_input = True

    rec, rows, events = faulty.run_with_fault(press)
    assert rows.shape[0] - 1 == INJECT_TICK
    with pytest.raises(Refused, match="e-stop input"):
        faulty.svc.reset()
    assert_tripped_safe_and_latched(faulty, rec, rows, events, "estop_input")


def test_an_estop_is_an_event_of_the_run_it_ended_even_when_the_run_ends_before_it_is_logged(faulty, monkeypatch):
    # the e-stop's thread is held after its trip until the loop has ended the run: what a loaded
    # host did to a parent_lost e-stop (its event had no run)
    trip = faulty.svc.interlock.trip

    def trip_then_lose_the_cpu(reason, **detail):
        tripped = trip(reason, **detail)
        assert wait_for(lambda: faulty.svc.health()["activity"] is None, 10)
        return tripped

    monkeypatch.setattr(faulty.svc.interlock, "trip", trip_then_lose_the_cpu)
    faulty._pending[INJECT_TICK] = lambda _faults: threading.Thread(
        target=faulty.svc.estop, kwargs={"source": "parent_lost"}).start()
    run_id = faulty.svc.start_run(RUN)
    rec = faulty.svc.wait_run(run_id, timeout=30)
    assert rec["status"] == "aborted" and rec["stop"]["reason"] == "estop"
    assert wait_for(lambda: any(e.kind == "estop" for e in faulty.store.events(run_id)), 10)
    estops = [e for e in faulty.store.events(run_id) if e.kind == "estop"]
    assert [e.detail for e in estops] == [{"source": "parent_lost"}]


def test_a_stalled_rig_read_trips_the_watchdog_and_the_run_ends_safe(faulty):
    def stall(faults):
        faults.stall_next_read_s = 2.5  # the driver hangs for 2.5 s (the simulated rig's watchdog: 1 s)

    rec, rows, events = faulty.run_with_fault(stall)
    assert rows.shape[0] - 1 == INJECT_TICK  # the stalled tick is the last one
    detail = assert_tripped_safe_and_latched(faulty, rec, rows, events, "watchdog")
    # how long past the 1 s timeout it tripped is the host's doing: tests/test_rt_loop.py pins
    # the stall on the test's clock
    assert "stalled_ms" in detail


@pytest.mark.parametrize("sample_time_s", [0.002, 0.01])
def test_the_fastest_allowed_runs_and_the_idle_monitor_after_them_never_trip_the_encoder_check(faulty, sample_time_s):
    """20 deg at 4 Hz (the largest amplitude at the highest frequency), then the idle
    monitor while the pendulum still swings on its closed muscles."""
    cfg = {"trajectory": {"amplitude_deg": 20.0, "frequency_hz": 4.0}, "controller": {"sample_time_s": sample_time_s},
           **RUN}
    rec, rows, events = faulty.run_with_fault(lambda faults: None, config=cfg)
    assert rec["status"] == "done" and not [e for e in events if e.kind == "trip"]
    top_speed = np.abs(np.diff(rows[:, COL["theta_rad"]])).max() / sample_time_s
    assert top_speed < faulty.svc.interlock.limits.max_joint_speed_rad_s / 2
    print(f"FIGURE fastest_run sample_time_s={sample_time_s} top_speed_rad_s={top_speed:.2f}")
    time.sleep(0.5)  # 10 idle ticks of the simulated rig (Rig.idle_period_s)
    assert faulty.svc.state == "idle", faulty.svc.interlock.trip_record


def test_leak_test_finds_a_leaky_muscle_and_passes_a_tight_rig_and_both_are_events(faulty):
    tight = faulty.svc.leak_test(hold_s=1.0)
    assert tight["pass"]
    faulty.rig.faults.leak_c_std_l_min_bar = [0.0, 0.5]
    leaky = faulty.svc.leak_test(hold_s=1.0)
    assert not leaky["pass"] and leaky["muscle1"]["pass"] and not leaky["muscle2"]["pass"]
    assert leaky["muscle2"]["decay_bar_s"] > 3 * leaky["tolerance_bar_s"]
    print(f"FIGURE leak tight={max(tight['muscle1']['decay_bar_s'], tight['muscle2']['decay_bar_s']):.4f} "
          f"leaky={leaky['muscle2']['decay_bar_s']:.4f} tolerance={leaky['tolerance_bar_s']}")
    assert wait_for(lambda: len([e for e in faulty.store.events(None) if e.kind == "leak_test"]) == 2, 5)
    logged = [e.detail for e in faulty.store.events(None) if e.kind == "leak_test"]
    assert [d["pass"] for d in logged] == [True, False]
    assert logged[1]["muscle2"]["decay_bar_s"] == pytest.approx(leaky["muscle2"]["decay_bar_s"])
    assert faulty.svc.state == "idle"  # a failed leak test is a finding, not a trip


def test_a_stop_asked_of_a_run_never_stops_the_next_valve_test(faulty):
    run_id = faulty.svc.start_run({"run": {"duration_s": 30.0}})
    assert wait_for(lambda: faulty.svc.state == "running", 10)
    assert faulty.svc.stop_run()
    assert faulty.svc.wait_run(run_id, timeout=30)["status"] == "done"
    result = faulty.svc.valve_test(1, "inlet_a")  # was refused: "test stopped" (the stale stop request)
    assert result["pass"] is True


def test_a_procedure_answers_only_once_its_activity_has_ended(faulty, monkeypatch):
    """The answer came before the loop thread cleared the activity: a caller's next step, sent
    at once, was refused "busy (rig_check)" (`ppam rig-check` on a loaded machine)."""
    activity_when_answered = []

    class Answer(Future):
        def set_result(self, result) -> None:
            activity_when_answered.append(faulty.svc.health()["activity"])
            super().set_result(result)

    put = faulty.svc._jobs.put

    def put_answered(job, *args, **kwargs) -> None:
        job.future = Answer()  # before the loop's thread can take it
        put(job, *args, **kwargs)

    monkeypatch.setattr(faulty.svc._jobs, "put", put_answered)
    assert faulty.svc.valve_test(1, "inlet_a")["pass"] is True
    assert faulty.svc.rig_check("channels")  # at once, as the rig check's next step
    assert activity_when_answered == [None, None]
