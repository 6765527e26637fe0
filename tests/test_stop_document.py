"""How a run ended is its stop document (server/runs/stop_document.py), written once; a database
from before stop documents gets one for each ended run when the rig process opens it."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from types import SimpleNamespace

from server.runs.stop_document import stop_of
from server.runs.storage import RunStore

OLD_SCHEMA = """
CREATE TABLE runs (id INTEGER PRIMARY KEY AUTOINCREMENT, created TEXT NOT NULL, ended TEXT, backend TEXT NOT NULL,
    config TEXT NOT NULL, versions TEXT NOT NULL, status TEXT NOT NULL, summary TEXT, loop TEXT, columns TEXT);
"""


def test_each_end_of_the_executor_is_one_stop_document() -> None:
    trip = SimpleNamespace(reason="estop", detail={"source": "Ada"})
    assert stop_of("completed", None, 10, 10).as_dict() == {"exit_status": "completed", "reason": "completed",
                                                           "ticks": 10, "samples": 10, "who": None}
    assert stop_of("stopped", None, 5, 5).status == "done"
    estop = stop_of("tripped", trip, 7, 6)
    assert (estop.exit_status, estop.reason, estop.who, estop.status) == ("aborted", "estop", "Ada", "aborted")
    full = stop_of("tripped", SimpleNamespace(reason="storage_error", detail={}), 7, 3)
    assert (full.exit_status, full.status) == ("failed", "failed")  # not the rig's fault: it could not be recorded
    assert stop_of("failed", None, 1, 1).status == "failed"


def test_the_stop_document_is_written_once(tmp_path: Path) -> None:
    store = RunStore.in_dir(tmp_path)
    run_id = store.create_run({}, {}, "sim", "running")
    store.end_run(run_id, stop_of("tripped", SimpleNamespace(reason="web_lost", detail={}), 4, 4).as_dict())
    store.end_run(run_id, stop_of("completed", None, 9, 9).as_dict())  # a late second writer changes nothing
    rec = store.get_run(run_id)
    assert rec.status == "aborted" and rec.stop["reason"] == "web_lost" and rec.ended is not None


def test_runs_found_unfinished_get_a_controller_lost_stop(tmp_path: Path) -> None:
    store = RunStore.in_dir(tmp_path)
    run_id = store.create_run({}, {}, "sim", "running")
    assert store.abort_unfinished("the rig process died") == [run_id]
    rec = store.get_run(run_id)
    assert rec.status == "aborted" and rec.stop == {"exit_status": "aborted", "reason": "controller_lost",
                                                    "ticks": 0, "samples": 0, "who": None}


def test_an_old_database_migrates_each_ended_run_to_a_stop_document(tmp_path: Path) -> None:
    db = sqlite3.connect(tmp_path / "runs.sqlite")
    db.executescript(OLD_SCHEMA)
    rows = [("done", {"end": "completed", "ended_by": "completed", "ticks": 100, "samples": 100}),
            ("done", {"end": "stopped", "ended_by": "stopped", "ticks": 40, "samples": 40}),
            ("aborted", {"end": "tripped", "ended_by": "estop", "ticks": 30, "samples": 30}),
            ("aborted", None),  # aborted by the next process's recovery: no summary
            ("running", None)]
    for status, summary in rows:
        db.execute("INSERT INTO runs (created, backend, config, versions, status, summary) VALUES "
                   "('2025-01-01T00:00:00', 'sim', '{}', '{}', ?, ?)", (status, None if summary is None else json.dumps(summary)))
    db.commit()
    readonly = RunStore.in_dir(tmp_path, readonly=True)  # before the migration: read as derived
    assert readonly.get_run(3).stop["reason"] == "estop"
    readonly.close()
    store = RunStore.in_dir(tmp_path)  # the rig process's writer migrates
    stops = {r.id: r.stop for r in store.list_runs()}
    assert stops[1]["exit_status"] == "completed" and stops[1]["ticks"] == 100
    assert stops[2]["exit_status"] == "stopped" and stops[3] == {"exit_status": "aborted", "reason": "estop",
                                                                  "ticks": 30, "samples": 30, "who": None}
    assert stops[4]["reason"] == "controller_lost" and stops[5] is None
    stored = db.execute("SELECT stop FROM runs WHERE id = 3").fetchone()[0]
    assert json.loads(stored)["reason"] == "estop"  # written into the file, not only derived
