"""Run storage: SQLite in WAL mode, runs + samples in chunks + events, read back as arrays."""

import sqlite3

import numpy as np
import pytest

from ppam_core.records import COLUMNS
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


def test_a_run_keeps_its_column_layout_and_an_older_layout_reads_into_todays(tmp_path):
    from ppam_core.records import COL, LEGACY_COLUMNS

    store = RunStore.in_dir(tmp_path)
    new_id = store.create_run({}, {}, "sim")
    assert store.stored_columns(new_id) == COLUMNS
    # a run recorded before layouts were kept: 20 columns, the one velocity column was the controller's
    old_id = store.create_run({}, {}, "sim")
    store._db.execute("UPDATE runs SET columns = NULL WHERE id = ?", (old_id,))
    legacy = np.arange(3 * len(LEGACY_COLUMNS), dtype=float).reshape(3, len(LEGACY_COLUMNS))
    store._db.execute("INSERT INTO samples (run_id, chunk, tick0, n, data, extra) VALUES (?, 0, 0, 3, ?, ?)",
                      (old_id, legacy.astype("<f8").tobytes(), np.zeros((3, N_EXTRA)).astype("<f8").tobytes()))
    store._db.commit()
    rows = store.read_samples(old_id)
    assert rows.shape == (3, len(COLUMNS))
    assert np.array_equal(rows[:, COL["omega_used_rad_s"]], legacy[:, 2])
    assert np.all(np.isnan(rows[:, COL["omega_rad_s"]]))  # the true velocity was not recorded then
    assert np.array_equal(rows[:, COL["m2_exhaust_b"]], legacy[:, -1])


def test_a_stored_config_that_no_longer_validates_is_read_as_stored_and_flagged(tmp_path):
    from server.runs.document import load_run_document

    store = RunStore.in_dir(tmp_path)
    stored = {"trajectory": {"frequency_hz": 1.75, "retired_key": 3}, "controller": {"kp": 250.0, "ps_nm": 999.0}}
    run_id = store.create_run(stored, {}, "sim")
    doc = load_run_document(store, run_id)
    assert doc.config.trajectory.frequency_hz == 1.75 and doc.config.controller.kp == 250.0  # kept as stored
    assert doc.config_stored == stored
    assert len(doc.config_problems) == 2
    assert any("trajectory.retired_key" in p for p in doc.config_problems)
    assert any("controller.ps_nm = 999.0" in p and "older version" in p for p in doc.config_problems)


def test_the_report_of_a_run_from_an_older_version_names_the_keys_it_refused(tmp_path):
    from server.runs.document import load_run_document
    from server.runs.report import report_json
    from server.runs.report_pdf import report_figures

    store = RunStore.in_dir(tmp_path)
    stored = {"trajectory": {"frequency_hz": 1.75, "retired_key": 3}}
    doc = load_run_document(store, store.create_run(stored, {}, "sim"))
    report = report_json(doc)
    assert report["config_stored"] == stored
    assert any("trajectory.retired_key" in p and "older version" in p for p in report["config_problems"])
    pages = list(report_figures(doc))
    text = "\n".join(t.get_text() for fig in pages for t in fig.findobj(lambda o: hasattr(o, "get_text")))
    assert "NOTE: trajectory.retired_key" in text
