"""Run storage: SQLite in WAL mode, runs + samples in chunks + events, read back as arrays."""

import sqlite3

import numpy as np
import pytest

from ppam_core.simulate import COLUMNS
from server.runs.storage import N_EXTRA, RunStore


def test_database_is_in_wal_mode_and_a_run_keeps_config_versions_status(tmp_path):
    store = RunStore.in_dir(tmp_path)
    run_id = store.create_run({"run": {"duration_s": 1.0}}, {"ppam": "x"}, "sim")
    assert sqlite3.connect(tmp_path / "runs.sqlite").execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    rec = store.get_run(run_id)
    assert (rec.status, rec.config, rec.versions, rec.backend) == ("queued", {"run": {"duration_s": 1.0}}, {"ppam": "x"}, "sim")
    store.set_status(run_id, "done", {"energy": {}}, {"ticks": 3})
    rec = store.get_run(run_id)
    assert rec.status == "done" and rec.summary == {"energy": {}} and rec.loop == {"ticks": 3} and rec.ended
    with pytest.raises(ValueError):
        store.set_status(run_id, "finished")


def test_chunks_read_back_as_one_array_in_simulate_columns(tmp_path):
    store = RunStore.in_dir(tmp_path)
    run_id = store.create_run({}, {}, "sim")
    rng = np.random.default_rng(0)
    rows = rng.normal(size=(120, len(COLUMNS)))
    extra = rng.normal(size=(120, N_EXTRA))
    for chunk, a in enumerate(range(0, 120, 50)):
        store.append_chunk(run_id, chunk, a, rows[a:a + 50], extra[a:a + 50])
    reader = RunStore.in_dir(tmp_path, readonly=True)  # another connection, as the web process
    assert np.array_equal(reader.read_samples(run_id), rows)
    ex = reader.read_extras(run_id)
    assert ex.accumulators.shape == (121, 8) and np.all(ex.accumulators[0] == 0)
    assert np.array_equal(ex.accumulators[1:], extra[:, :8]) and np.array_equal(ex.compute_s, extra[:, 9])
    assert reader.sample_count(run_id) == 120
    with pytest.raises(ValueError):
        store.append_chunk(run_id, 9, 120, rows[:5, :3], extra[:5])


def test_events_belong_to_a_run_or_to_the_rig(tmp_path):
    store = RunStore.in_dir(tmp_path)
    run_id = store.create_run({}, {}, "sim")
    store.add_event(run_id, 1.25, "trip", {"reason": "overpressure", "p": np.float64(4.6)})
    store.add_event(None, None, "valve_test", {"pass": True})
    (ev,) = store.events(run_id)
    assert (ev.kind, ev.t_s, ev.detail) == ("trip", 1.25, {"reason": "overpressure", "p": 4.6})
    assert [e.kind for e in store.events(None)] == ["valve_test"]


def test_runs_left_running_by_a_dead_process_are_marked_aborted(tmp_path):
    store = RunStore.in_dir(tmp_path)
    a = store.create_run({}, {}, "sim", status="running")
    b = store.create_run({}, {}, "sim")
    store.set_status(b, "done")
    store.close()
    again = RunStore.in_dir(tmp_path)
    assert again.abort_unfinished("controller died") == [a]
    assert again.get_run(a).status == "aborted" and again.get_run(b).status == "done"
    assert again.events(a)[0].detail == {"reason": "controller died"}
    assert [r.id for r in again.list_runs()] == [b, a]
