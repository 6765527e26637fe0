"""Recovery of a damaged runs.sqlite (`ppam db recover`): the damaged file is moved aside (with
its WAL, so nothing is lost that could still be read), and every run that still reads whole
(its row, its samples, its events) is copied, with its id, into a fresh runs.sqlite. Rig-level
events are copied as far as they read. Nothing is ever written into the damaged file."""

from __future__ import annotations

import os
import sqlite3
import time
from pathlib import Path

from server.runs.storage import DB_FILE, RunStore, check_database

SAMPLE_COLUMNS = "run_id, chunk, tick0, n, data, extra"
EVENT_COLUMNS = "run_id, t_s, wall, kind, detail"


def _readable_ids(db: sqlite3.Connection) -> list[int]:
    """The run ids that can be listed, up to the first unreadable page."""
    ids: list[int] = []
    try:
        for (run_id,) in db.execute("SELECT id FROM runs ORDER BY id"):
            ids.append(int(run_id))
    except sqlite3.DatabaseError:
        pass
    return ids


def _run_columns(old: sqlite3.Connection, new: sqlite3.Connection) -> str:
    """The runs table's columns both files have (an older file may lack newer ones)."""
    def names(db: sqlite3.Connection) -> list[str]:
        return [r[1] for r in db.execute("PRAGMA table_info(runs)")]
    have = set(names(old))
    return ", ".join(c for c in names(new) if c in have)


def _copy_run(old: sqlite3.Connection, new: sqlite3.Connection, run_id: int, run_columns: str) -> bool:
    try:
        run = old.execute(f"SELECT {run_columns} FROM runs WHERE id = ?", (run_id,)).fetchone()
        samples = old.execute(f"SELECT {SAMPLE_COLUMNS} FROM samples WHERE run_id = ? ORDER BY chunk", (run_id,)).fetchall()
        events = old.execute(f"SELECT {EVENT_COLUMNS} FROM events WHERE run_id = ? ORDER BY id", (run_id,)).fetchall()
    except sqlite3.DatabaseError:
        return False
    if run is None:
        return False
    with new:
        new.execute(f"INSERT INTO runs ({run_columns}) VALUES ({', '.join('?' * len(run))})", run)
        new.executemany(f"INSERT INTO samples ({SAMPLE_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?)", samples)
        new.executemany(f"INSERT INTO events ({EVENT_COLUMNS}) VALUES (?, ?, ?, ?, ?)", events)
    return True


def _copy_rig_events(old: sqlite3.Connection, new: sqlite3.Connection) -> int:
    rows = []
    try:
        for row in old.execute(f"SELECT {EVENT_COLUMNS} FROM events WHERE run_id IS NULL ORDER BY id"):
            rows.append(row)
    except sqlite3.DatabaseError:
        pass
    with new:
        new.executemany(f"INSERT INTO events ({EVENT_COLUMNS}) VALUES (?, ?, ?, ?, ?)", rows)
    return len(rows)


def _copy_series(old: sqlite3.Connection, new: sqlite3.Connection, runs: set[int]) -> int:
    """The series that still read, with their runs that were recovered (a series keeps its plan:
    a lost run is made again on resume)."""
    copied = 0
    try:
        series = old.execute("SELECT id, created, updated, plan, status, cause, optimum FROM series ORDER BY id").fetchall()
    except sqlite3.DatabaseError:  # none (an older file) or unreadable
        return 0
    for row in series:
        try:
            members = old.execute("SELECT series_id, run_id, idx, point, run_values, objective, tracking_rms_deg, "
                                  "counted FROM series_runs WHERE series_id = ?", (row[0],)).fetchall()
        except sqlite3.DatabaseError:
            members = []
        with new:
            new.execute("INSERT INTO series (id, created, updated, plan, status, cause, optimum) VALUES "
                        "(?, ?, ?, ?, ?, ?, ?)", row)
            new.executemany("INSERT INTO series_runs (series_id, run_id, idx, point, run_values, objective, "
                            "tracking_rms_deg, counted) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                            [m for m in members if m[1] in runs])
        copied += 1
    return copied


def recover_database(data_dir: Path) -> dict:
    """Move DIR/runs.sqlite aside and rebuild it from what reads. The caller holds the
    directory's owner lock (no other process may have the file open)."""
    path = Path(data_dir) / DB_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    problems = check_database(path)
    aside = path.with_name(f"{DB_FILE}.damaged-{time.strftime('%Y%m%d-%H%M%S')}")
    for suffix in ("-wal", "-shm"):
        side = path.with_name(path.name + suffix)
        if side.exists():
            os.replace(side, aside.with_name(aside.name + suffix))
    os.replace(path, aside)
    RunStore(path).close()  # a fresh database with the current schema
    old = sqlite3.connect(aside, timeout=5.0)
    new = sqlite3.connect(path, timeout=5.0)
    try:
        listed = _readable_ids(old)
        try:
            run_columns = _run_columns(old, new)
        except sqlite3.DatabaseError:  # the schema itself does not read: nothing to copy
            listed, run_columns = [], ""
        recovered = [rid for rid in listed if _copy_run(old, new, rid, run_columns)]
        rig_events = _copy_rig_events(old, new)
        series = _copy_series(old, new, set(recovered))
    finally:
        old.close()
        new.close()
    return {"damaged": str(aside), "problems": problems, "database": str(path), "runs_listed": len(listed),
            "runs_recovered": recovered, "runs_unreadable": [rid for rid in listed if rid not in recovered],
            "rig_events_recovered": rig_events, "series_recovered": series}
