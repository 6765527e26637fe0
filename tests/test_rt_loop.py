"""The real-time loop on the simulated rig: the same controller as offline, chunked recording,
timing kept, watchdog. (Timing figures are benchmarks, not asserted here.)"""

import threading

import numpy as np
import pytest

from hardware.calibration import nominal_calibration
from hardware.channel_map import load_channel_map
from hardware.interlock import Interlock
from hardware.rig_io import RigIO
from hardware.sim_rig import SensorModel, SimRig
from ppam_core.config import load_config
from ppam_core.controller import Controller
from ppam_core.params import resolve
from ppam_core.records import COL
from ppam_core.simulate import simulate
from server.control.rt_loop import DeadlineClock, Heartbeat, Watchdog, check_period, chunk_ticks, run_experiment

SHORT = ["run.duration_s=1.5", "energy.start_s=0.5"]


def loop_on_sim_rig(cfg, rig=None, **kw):
    rp = resolve(cfg)
    rig = rig or SimRig(cfg, sensors=(SensorModel(noise_v=0.0), SensorModel(noise_v=0.0)))
    io = RigIO(rig, Interlock(), nominal_calibration(load_channel_map()))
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


def test_watchdog_trips_the_interlock_and_makes_the_rig_safe_when_the_loop_stalls():
    cfg = load_config(sets=SHORT)
    rig = SimRig(cfg)
    io = RigIO(rig, Interlock(), nominal_calibration(load_channel_map()))
    hb = Heartbeat()
    dog = Watchdog(hb, io.interlock, rig)
    dog.start()
    try:
        rig.faults.stall_next_read_s = 0.0
        rp = resolve(cfg)
        ticks = {"n": 0}

        def stall_once(chunk, tick0, rows, extra):
            ticks["n"] += 1
            if ticks["n"] == 2:
                rig.faults.stall_next_read_s = 0.3  # the driver hangs for 300 ms
        out = run_experiment(io, Controller(rp.controller), rp, 750, on_chunk=stall_once, heartbeat=hb)
    finally:
        dog.stop()
    assert io.interlock.trip_record.reason == "watchdog"
    assert out.end == "tripped" and out.ticks < 750


def test_deadline_clock_restarts_the_schedule_after_an_overrun_and_period_is_bounded():
    clock = DeadlineClock(0.002)
    clock.start()
    d0 = clock.deadline_ns
    clock.advance(d0 + 10_000_000)  # 10 ms late
    assert clock.deadline_ns == d0 + 10_000_000 + 2_000_000 and clock.rebased == 1
    check_period(0.001)
    check_period(0.01)
    with pytest.raises(ValueError):
        check_period(0.02)
