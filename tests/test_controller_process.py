"""The rig process: commands, telemetry and the e-stop latch (real processes, real
SQLite files). A lost parent: tests/test_faults_processes.py."""

import time

import pytest

from ppam_core.config import ConfigError
from ppam_core.records import COLUMNS
from server.control.errors import Refused, RigUnavailable
from server.control.rig_client import RigClient, wait_for
from server.runs.storage import RunStore

SHORT_RUN = {"run": {"duration_s": 1.0}, "energy": {"start_s": 0.5}}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    data = tmp_path_factory.mktemp("data")
    c = RigClient("sim", data).start()
    yield c
    c.shutdown()


def ended(client, run_id):
    rec = RunStore.in_dir(client.data_dir, readonly=True).get_run(run_id)
    return rec is not None and rec.status in ("done", "aborted", "failed")


def test_a_run_is_stored_with_its_samples_summary_and_loop_figures(client):
    assert client.health()["state"] == "idle" and client.health()["pid"] == client.pid
    sub = client.subscribe(maxlen=10_000)
    run_id = client.start_run(SHORT_RUN)
    assert wait_for(lambda: ended(client, run_id), 60)
    store = RunStore.in_dir(client.data_dir, readonly=True)
    rec = store.get_run(run_id)
    assert rec.status == "done" and rec.config["run"]["duration_s"] == 1.0
    assert store.read_samples(run_id).shape == (500, len(COLUMNS))
    assert rec.loop["ticks"] == 500 and "jitter_p99_s" in rec.loop
    assert rec.summary["energy"]["periods"] == pytest.approx(1.0)
    # the run's messages up to the status that ends it: its record is stored before that status is
    # sent, so the last telemetry may still be on its way when the run reads as ended
    msgs = [sub.get(timeout=30)]
    while not (msgs[-1]["kind"] == "status" and msgs[-1]["event"] == "run_ended"):
        msgs.append(sub.get(timeout=30))
    run_telemetry = [m for m in msgs if m["kind"] == "telemetry" and m["run_id"] == run_id]
    # decimated by tick, not by wall time: every 10th of the 500 ticks (50 Hz at 2 ms), in order;
    # the loop drops (and counts) telemetry rather than wait when the process queue is full
    ticks = [m["tick"] for m in run_telemetry]
    assert ticks and ticks == sorted(set(ticks)) and set(ticks) <= set(range(10, 501, 10))
    if client.health()["telemetry_dropped"] == 0:
        assert ticks == list(range(10, 501, 10))
    assert {"theta_deg", "p1_bar", "p2_des_bar", "signals", "ps_nm"} <= set(run_telemetry[0])
    assert any(m["kind"] == "status" and m["event"] == "started" for m in msgs)
    assert [e.kind for e in store.events(run_id)][0] == "start"


def test_bad_config_is_refused_by_name_and_nothing_starts(client):
    with pytest.raises(ConfigError, match="trajectory.frequency_hz"):
        client.start_run({"trajectory": {"frequency_hz": 99}})
    assert client.health()["state"] == "idle"


def test_estop_latches_until_reset_and_is_an_event(client):
    run_id = client.start_run({"run": {"duration_s": 5.0}})
    time.sleep(0.3)
    with pytest.raises(Refused, match="busy"):
        client.valve_test(1, "inlet_a")  # refused while a run is active
    client.estop()
    assert client.health()["state"] == "tripped"
    assert wait_for(lambda: ended(client, run_id), 5)
    store = RunStore.in_dir(client.data_dir, readonly=True)
    assert store.get_run(run_id).status == "aborted"
    assert "trip" in [e.kind for e in store.events(run_id)]
    with pytest.raises(Refused, match="reset first"):
        client.start_run(SHORT_RUN)
    client.reset()
    assert client.health()["state"] == "idle"


def test_gains_change_and_valve_test_answers_through_the_process(client):
    assert client.set_gains(300, 30, 0)["kp"] == 300
    with pytest.raises(ConfigError):
        client.set_gains(-1, 30, 0)
    r = client.valve_test(2, "inlet_a", pulses=2)
    assert r["pass"] and {"pressure_slope_bar_s", "expected_slope_bar_s"} <= set(r)


def test_a_controller_not_ready_in_time_is_stopped_and_named_not_an_empty_error(tmp_path):
    slow = RigClient("sim", tmp_path)
    with pytest.raises(RigUnavailable, match=r"rig process was not ready within 0\.001 s"):
        slow.start(timeout_s=0.001)  # a process start alone takes longer: importing numba
    assert not slow.alive()  # not left starting in the background
