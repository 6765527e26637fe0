"""The real-time loop on the simulated rig: the same controller as offline, chunked recording,
timing kept, the overrun policy and the watchdog. (Timing figures are benchmarks, not asserted
here; late ticks and stalls are forced on the test's clock, tests/clocks.py.)"""

import os
import struct
import threading
import time

import numpy as np
import pytest
from clocks import ManualClock

from hardware.calibration import nominal_calibration
from hardware.channel_map import load_channel_map
from hardware.interlock import Interlock, InterlockLimits
from hardware.rig_io import RigIO
from hardware.sim_rig import SensorModel, SimRig
from ppam_core.config import load_config
from ppam_core.controller import Controller
from ppam_core.params import resolve
from ppam_core.records import COL
from ppam_core.simulate import simulate
from server.control.programs import run_experiment
from server.control.rig_service import overrun_trip, rig_interlock
from server.control.rt_loop import (
    DeadlineClock,
    Heartbeat,
    LoopClock,
    Watchdog,
    check_period,
    chunk_ticks,
    watchdog_timeout_s,
)
from server.control.rt_priority import CPU_LATENCY_DEVICE, cpu_latency_held

SHORT = ["run.duration_s=1.5", "energy.start_s=0.5"]


def loop_on_sim_rig(cfg, rig=None, **kw):
    rp = resolve(cfg)
    rig = rig or SimRig(cfg, sensors=(SensorModel(noise_v=0.0), SensorModel(noise_v=0.0)))
    io = RigIO(rig, rig_interlock(rig, cfg), nominal_calibration(load_channel_map()))
    chunks = []
    n = int(round(cfg.run.duration_s / cfg.controller.sample_time_s))
    out = run_experiment(io, Controller(rp.controller), rp, n, on_chunk=lambda *c: chunks.append(c), **kw)
    return out, chunks, io


def test_loop_on_noise_free_sim_rig_reproduces_the_offline_simulation():
    cfg = load_config(sets=SHORT)
    out, chunks, _ = loop_on_sim_rig(cfg)
    ref = simulate(cfg)
    assert out.end == "completed" and out.ticks == ref.records.shape[0]
    # only the encoder's 0.088 deg quantisation separates the two
    assert np.max(np.abs(out.records[:, COL["theta_rad"]] - ref.records[:, COL["theta_rad"]])) < np.radians(0.3)
    assert np.allclose(out.records[:, COL["t_s"]], ref.records[:, COL["t_s"]])
    torque, torque_ref = out.records[:, COL["torque_nm"]], ref.records[:, COL["torque_nm"]]
    # valve switching may fall a tick apart: compare the torque histories in the rms
    assert np.sqrt(np.mean((torque - torque_ref) ** 2)) < 0.05 * np.sqrt(np.mean(torque_ref**2))
    acc_ref = ref.accumulators[-1] - ref.accumulators[0]
    assert out.accumulators[-1] == pytest.approx(acc_ref, rel=0.1)


def test_samples_are_handed_over_in_chunks_of_at_most_100_ms():
    cfg = load_config(sets=SHORT)
    out, chunks, _ = loop_on_sim_rig(cfg)
    # 90 ms of data per chunk leaves the commit time inside the 100 ms loss bound
    assert chunk_ticks(0.002) == 45 and chunk_ticks(0.01) == 9
    assert all(rows.shape[0] <= 45 for _, _, rows, _ in chunks)
    assert [c[0] for c in chunks] == list(range(len(chunks)))
    assert np.array_equal(np.vstack([c[2] for c in chunks]), out.records)
    assert out.timing.summary()["ticks"] == out.ticks


def test_timing_summary_has_histogram_and_deadline_counts():
    cfg = load_config(sets=SHORT)
    out, _, _ = loop_on_sim_rig(cfg)
    s = out.timing.summary()
    assert sum(s["jitter_histogram"]["counts"]) == s["ticks"] == out.ticks
    assert 0 <= s["missed"] <= s["ticks"] and s["jitter_max_s"] >= s["jitter_p99_s"] >= 0


def _open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


def test_a_cpu_latency_request_is_written_held_while_inside_and_closed_after(tmp_path):
    device = tmp_path / "cpu_dma_latency"  # a file where the kernel's device would be
    device.write_bytes(b"")
    before = _open_fds()
    with cpu_latency_held(0, str(device)) as held:
        assert held == 0
        assert struct.unpack("i", device.read_bytes()) == (0,)  # the 32-bit request the kernel reads
        assert len(_open_fds() - before) == 1  # held open: closing it drops the request
    assert _open_fds() == before


def test_no_cpu_latency_is_held_when_switched_off_or_not_permitted(tmp_path, monkeypatch):
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    monkeypatch.setenv("PPAM_CPU_LATENCY_US", "off")
    with cpu_latency_held(device=str(device)) as held:
        assert held is None and device.read_bytes() == b""
    monkeypatch.setenv("PPAM_CPU_LATENCY_US", "10")
    with cpu_latency_held(device=str(device)) as held:
        assert held == 10
    before = _open_fds()
    with cpu_latency_held(0, str(tmp_path / "no" / "such" / "device")) as held:  # as without root
        assert held is None
    assert _open_fds() == before


@pytest.mark.skipif(not os.access(CPU_LATENCY_DEVICE, os.W_OK), reason="the PM QoS device is root's")
def test_a_watched_program_holds_the_cpus_awake_while_it_runs_and_reports_it():
    seen = []

    def on_chunk(*_):  # the kernel's current target, read from the device, during the run
        with open(CPU_LATENCY_DEVICE, "rb") as f:
            seen.append(struct.unpack("i", f.read(4))[0])

    cfg = load_config(sets=["run.duration_s=0.3", "energy.start_s=0.1"])
    rp = resolve(cfg)
    rig = SimRig(cfg)
    io = RigIO(rig, rig_interlock(rig, cfg), nominal_calibration(load_channel_map()))
    out = run_experiment(io, Controller(rp.controller), rp, 150, on_chunk=on_chunk)
    assert out.timing.summary()["cpu_latency_us"] == 0
    assert seen[:3] == [0, 0, 0]  # the three full chunks of 45 ticks, handed over inside the loop


def test_a_trip_mid_run_ends_it_in_the_safe_state():
    cfg = load_config(sets=SHORT)
    rig = SimRig(cfg)
    rig.faults.stuck_open.update({4, 5})  # muscle 2's inlets stuck open, its exhausts stuck shut:
    rig.faults.stuck_closed.update({6, 7})  # the controller cannot hold the pressure
    out, _, io = loop_on_sim_rig(cfg, rig=rig)
    assert out.end == "tripped" and io.interlock.trip_record.reason == "overpressure"
    assert out.records[-1, COL["m1_inlet_a"]:].tolist() == [0, 0, 1, 1, 0, 0, 1, 1]
    assert rig.supply is False and rig.vent is True


def test_stop_request_ends_the_run_at_the_next_tick():
    cfg = load_config(sets=SHORT)
    stop = threading.Event()
    stop.set()
    out, _, _ = loop_on_sim_rig(cfg, stop=stop)
    assert out.end == "stopped" and out.ticks == 1


class LateRig(SimRig):
    """The simulated rig whose reads, on the ticks in `late`, take `late_s` on the test's clock
    (a forced late tick: deterministic, whatever the host does); `during_read` runs in that time
    (e.g. the watchdog's look at the heartbeat)."""

    def __init__(self, cfg, clock: ManualClock, late: range, late_s: float, during_read=None):
        super().__init__(cfg)
        self.clock, self.late, self.late_s, self.during_read = clock, late, late_s, during_read
        self.reads = 0

    def read(self):
        if self.reads in self.late:
            self.clock.advance_s(self.late_s)
            if self.during_read:
                self.during_read()
        self.reads += 1
        return super().read()


def loop_on_the_test_clock(cfg, rig: LateRig, overrun_trip: int | None, during=None):
    rp = resolve(cfg)
    io = RigIO(rig, Interlock(InterlockLimits(overrun_trip=overrun_trip)),
               nominal_calibration(load_channel_map()))
    hb = Heartbeat(rig.clock)
    n = int(round(cfg.run.duration_s / cfg.controller.sample_time_s))
    out = run_experiment(io, Controller(rp.controller), rp, n, on_chunk=lambda *c: None, heartbeat=hb)
    return out, io, hb


def test_on_the_simulated_rig_missed_deadlines_are_counted_and_never_trip():
    cfg = load_config(sets=SHORT)
    clock = ManualClock()
    rig = LateRig(cfg, clock, late=range(0, 10**9), late_s=3 * 0.002)  # every tick ends 2 periods late
    out, io, _ = loop_on_the_test_clock(cfg, rig, overrun_trip(rig, cfg))
    assert overrun_trip(rig, cfg) is None
    assert out.end == "completed" and out.ticks == 750 and not io.interlock.tripped
    s = out.timing.summary()
    assert s["missed"] == 750 and s["missed_fraction"] == 1.0  # reported, every one


class CardPlant(LateRig):
    """The card's policy (a plant that moves on in real time) on the simulated plant: no NI
    card exists here, and the policy is the rig's class attribute, nothing else."""

    plant_follows_wall_clock = True


def test_on_the_card_overrun_trip_missed_deadlines_within_250_ticks_trip_the_loop_safe():
    cfg = load_config(sets=[*SHORT, "loop.overrun_trip=7"])
    late = range(300, 10**9)  # on time for 300 ticks, then every tick late
    rig = CardPlant(cfg, ManualClock(), late=late, late_s=3 * 0.002)
    assert overrun_trip(rig, cfg) == 7 and overrun_trip(rig, load_config()) == 10  # loop.overrun_trip's default
    out, io, _ = loop_on_the_test_clock(cfg, rig, overrun_trip(rig, cfg))
    assert io.interlock.trip_record.reason == "overrun"
    assert io.interlock.trip_record.detail == {"misses": 7, "window_ticks": 250}
    # the 7th late tick (tick 306) latches; the next one reads the trip and writes the safe state
    assert out.end == "tripped" and out.ticks == 308
    assert out.timing.summary()["missed"] == 308 - 300
    assert out.records[-1, COL["m1_inlet_a"]:].tolist() == [0, 0, 1, 1, 0, 0, 1, 1]


def test_isolated_late_ticks_on_the_card_do_not_trip():
    cfg = load_config(sets=SHORT)
    rig = CardPlant(cfg, ManualClock(), late=range(0, 750, 50), late_s=3 * 0.002)  # 1 in 50: 5 per 250
    out, io, _ = loop_on_the_test_clock(cfg, rig, overrun_trip(rig, cfg))
    assert out.end == "completed" and not io.interlock.tripped
    assert out.timing.summary()["missed"] == 15


@pytest.mark.parametrize("rig_class", [LateRig, CardPlant], ids=["simulated rig", "card policy"])
def test_the_watchdog_trips_a_stalled_loop_and_makes_the_rig_safe(rig_class):
    cfg = load_config(sets=SHORT)
    clock = ManualClock()
    looks = []

    def watchdog_looks():  # the watchdog thread's look while the read hangs
        looks.append(dog.check())

    rig = rig_class(cfg, clock, late=range(100, 101), late_s=1.2, during_read=watchdog_looks)  # hangs 1.2 s
    io = RigIO(rig, Interlock(InterlockLimits(overrun_trip=overrun_trip(rig, cfg))),
               nominal_calibration(load_channel_map()))
    hb = Heartbeat(clock)
    dog = Watchdog(hb, io.interlock, rig)  # not started: the test makes its looks
    rp = resolve(cfg)
    seen_before = []
    out = run_experiment(io, Controller(rp.controller), rp, 750, heartbeat=hb,
                         on_chunk=lambda *c: seen_before.append(dog.check()))
    assert looks == [True] and not any(seen_before[:2])  # 2 chunks of healthy beats: no trip
    rec = io.interlock.trip_record
    assert rec.reason == "watchdog"
    assert rec.detail["stalled_ms"] == pytest.approx(1202.0)  # the hung read plus its tick's 2 ms wait
    assert out.end == "tripped" and out.ticks == 101  # the hung tick reads the latch, writes safe
    assert rig.supply is False and rig.vent is True
    assert out.records[-1, COL["m1_inlet_a"]:].tolist() == [0, 0, 1, 1, 0, 0, 1, 1]


def test_a_watchdog_look_at_fresh_or_unarmed_beats_never_trips():
    clock = ManualClock()
    rig = SimRig()
    il = Interlock()
    hb = Heartbeat(clock)
    dog = Watchdog(hb, il, rig)
    clock.advance_s(10.0)
    assert not dog.check()  # not armed: no loop to watch
    hb.arm(0.05)
    clock.advance_s(0.05)
    assert not dog.check()  # exactly at the timeout: still alive
    hb.beat()
    clock.advance_s(0.049)
    assert not dog.check() and not il.tripped
    clock.advance_s(0.002)
    assert dog.check() and il.trip_record.reason == "watchdog"


def test_a_sleeping_disarmed_watchdog_wakes_when_armed_trips_a_stall_and_stops_when_told():
    clock = ManualClock()
    rig = SimRig()
    il = Interlock()
    hb = Heartbeat(clock)
    dog = Watchdog(hb, il, rig, check_s=0.001)
    dog.start()
    clock.advance_s(10.0)  # disarmed: asleep, it sees nothing of this
    hb.arm(0.05)
    clock.advance_s(1.0)  # a stalled loop
    for _ in range(5000):  # the thread's next look, however busy the host
        if il.tripped:
            break
        threading.Event().wait(0.001)
    assert il.tripped and il.trip_record.reason == "watchdog"
    assert hb.armed_timeout_ns == 0  # a trip disarms: the thread goes back to sleep
    dog.stop()
    dog.join(timeout=30.0)
    assert not dog.is_alive()  # stop wakes a sleeping watchdog


class SpinRecordingClock(ManualClock):
    """The test's clock, noting whether each of the loop's waits asked to spin."""

    def __init__(self):
        super().__init__()
        self.spins: list[bool] = []

    def wait_until_ns(self, deadline_ns: int, spin: bool = True) -> int:
        self.spins.append(spin)
        return super().wait_until_ns(deadline_ns, spin)


@pytest.mark.parametrize(("rig_class", "spins"), [(LateRig, False), (CardPlant, True)],
                         ids=["simulated rig", "card policy"])
def test_the_loop_spins_before_its_deadlines_only_where_the_plant_follows_the_wall_clock(rig_class, spins):
    cfg = load_config(sets=SHORT)
    rig = rig_class(cfg, SpinRecordingClock(), late=range(0), late_s=0.0)
    out, _, _ = loop_on_the_test_clock(cfg, rig, overrun_trip(rig, cfg))
    assert out.end == "completed" and len(rig.clock.spins) == out.ticks == 750
    assert set(rig.clock.spins) == {spins}


def test_a_deadline_reached_without_spinning_reads_the_clock_only_around_its_sleep(monkeypatch):
    reads = []
    real = time.perf_counter_ns
    monkeypatch.setattr(time, "perf_counter_ns", lambda: reads.append(1) or real())
    clock = LoopClock()
    deadline_ns = real() + 2_000_000
    assert clock.wait_until_ns(deadline_ns, spin=False) >= deadline_ns
    assert len(reads) <= 3  # before the sleep, after it, and once more only had it woken early


def test_deadline_clock_restarts_the_schedule_after_an_overrun_and_period_is_bounded():
    clock = DeadlineClock(0.002)
    clock.start()
    d0 = clock.deadline_ns
    clock.advance(d0 + 10_000_000)  # 10 ms late
    assert clock.deadline_ns == d0 + 10_000_000 + 2_000_000
    check_period(0.001)
    check_period(0.01)
    with pytest.raises(ValueError):
        check_period(0.02)


@pytest.mark.parametrize(("rig_class", "trips"), [(LateRig, False), (CardPlant, True)],
                         ids=["simulated rig", "card policy"])
def test_a_100_ms_stall_trips_a_real_plants_loop_but_not_a_simulated_one(rig_class, trips):
    """A real plant moves on while the loop stalls (20 periods, 50 ms, then the watchdog trips);
    a simulated plant waits for the loop, so there only a hung loop (1 s) is tripped."""
    cfg = load_config(sets=SHORT)
    clock = ManualClock()
    looks = []

    def watchdog_looks():
        looks.append(dog.check())

    rig = rig_class(cfg, clock, late=range(100, 101), late_s=0.1, during_read=watchdog_looks)
    io = RigIO(rig, Interlock(InterlockLimits(overrun_trip=overrun_trip(rig, cfg))),
               nominal_calibration(load_channel_map()))
    hb = Heartbeat(clock)
    dog = Watchdog(hb, io.interlock, rig)
    rp = resolve(cfg)
    out = run_experiment(io, Controller(rp.controller), rp, 750, heartbeat=hb, on_chunk=lambda *c: None)
    assert looks == [trips]
    assert out.end == ("tripped" if trips else "completed")
    assert watchdog_timeout_s(rig, cfg.controller.sample_time_s) == (0.05 if trips else 1.0)
