"""A series' plan and progress in runs.sqlite, beside its runs, so that a series survives a
restart of the service and resumes where it stopped (docs/series.md).

Tables
- series(id, created, updated, plan JSON, status, cause JSON, optimum JSON) with status in
  running|stopped|cancelled|done|failed; `stopped` is resumable (a trip, Ctrl-C, a restart);
- series_runs(series_id, run_id, idx, point, run_values JSON, objective, tracking_rms_deg,
  counted): each run the series made; `counted` = 1 for a run that completed and counts as the
  plan's run number `idx`, 0 for an attempt that ended otherwise (it is run again on resume).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any, Literal, get_args

SeriesStatus = Literal["running", "stopped", "cancelled", "done", "failed"]
SERIES_STATUSES: tuple[str, ...] = get_args(SeriesStatus)
RESUMABLE = ("stopped",)

SERIES_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS series (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    created TEXT NOT NULL,
    updated TEXT NOT NULL,
    plan TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN {SERIES_STATUSES!r}),
    cause TEXT,
    optimum TEXT
);
CREATE TABLE IF NOT EXISTS series_runs (
    series_id INTEGER NOT NULL REFERENCES series(id),
    run_id INTEGER NOT NULL REFERENCES runs(id),
    idx INTEGER NOT NULL,
    point INTEGER NOT NULL,
    run_values TEXT NOT NULL,
    objective REAL,
    tracking_rms_deg REAL,
    counted INTEGER NOT NULL,
    PRIMARY KEY (series_id, run_id)
);
"""


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime())


@dataclass(frozen=True)
class SeriesRun:
    run_id: int
    index: int
    point: int
    values: dict[str, float]
    objective: float | None
    tracking_rms_deg: float | None
    counted: bool

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class SeriesRecord:
    id: int
    created: str
    updated: str
    plan: dict
    status: str
    cause: dict | None
    optimum: dict | None


class SeriesTables:
    """RunStore's series methods (the same connection, the same single writer)."""

    _db: Any

    def create_series(self, plan: dict) -> int:
        now = _now()
        cur = self._db.execute("INSERT INTO series (created, updated, plan, status) VALUES (?, ?, ?, 'running')",
                               (now, now, json.dumps(plan)))
        self._db.commit()
        return int(cur.lastrowid)

    def set_series(self, series_id: int, status: str, cause: dict | None = None, optimum: dict | None = None,
                   wall: str | None = None) -> None:
        """`cause` replaces the last one (None clears it: a resumed series); `optimum` is kept unless given."""
        if status not in SERIES_STATUSES:
            raise ValueError(f"series status '{status}' not in {SERIES_STATUSES}")
        self._db.execute("UPDATE series SET status = ?, updated = ?, cause = ?, optimum = COALESCE(?, optimum) "
                         "WHERE id = ?", (status, wall or _now(), None if cause is None else json.dumps(cause),
                                          None if optimum is None else json.dumps(optimum), series_id))
        self._db.commit()

    def add_series_run(self, series_id: int, run: dict, wall: str | None = None) -> None:
        self._db.execute(
            "INSERT OR REPLACE INTO series_runs (series_id, run_id, idx, point, run_values, objective, "
            "tracking_rms_deg, counted) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (series_id, run["run_id"], run["index"], run["point"], json.dumps(run["values"]), run["objective"],
             run["tracking_rms_deg"], int(bool(run["counted"]))))
        self._db.execute("UPDATE series SET updated = ? WHERE id = ?", (wall or _now(), series_id))
        self._db.commit()

    def stop_unfinished_series(self, reason: str) -> list[int]:
        """Series left running by a process that died or stopped: stopped (resumable), with why."""
        ids = [r[0] for r in self._db.execute("SELECT id FROM series WHERE status = 'running'")]
        for series_id in ids:
            self._db.execute("UPDATE series SET status = 'stopped', updated = ?, cause = ? WHERE id = ?",
                             (_now(), json.dumps({"reason": "restart", "detail": reason}), series_id))
        self._db.commit()
        return ids

    def get_series(self, series_id: int) -> SeriesRecord | None:
        row = self._db.execute("SELECT id, created, updated, plan, status, cause, optimum FROM series WHERE id = ?",
                               (series_id,)).fetchone()
        return None if row is None else _series(row)

    def list_series(self, limit: int = 100) -> list[SeriesRecord]:
        rows = self._db.execute("SELECT id, created, updated, plan, status, cause, optimum FROM series "
                                "ORDER BY id DESC LIMIT ?", (limit,)).fetchall()
        return [_series(r) for r in rows]

    def series_runs(self, series_id: int) -> list[SeriesRun]:
        rows = self._db.execute(
            "SELECT run_id, idx, point, run_values, objective, tracking_rms_deg, counted FROM series_runs "
            "WHERE series_id = ? ORDER BY run_id", (series_id,)).fetchall()
        return [SeriesRun(int(r[0]), int(r[1]), int(r[2]), json.loads(r[3]), r[4], r[5], bool(r[6])) for r in rows]

    def series_run_times(self, series_id: int) -> dict[int, tuple[str, str | None]]:
        """run id -> (created, ended) of the series' runs."""
        return {int(r[0]): (r[1], r[2]) for r in self._db.execute(
            "SELECT runs.id, runs.created, runs.ended FROM runs JOIN series_runs ON series_runs.run_id = runs.id "
            "WHERE series_runs.series_id = ?", (series_id,))}


def _series(row: tuple) -> SeriesRecord:
    return SeriesRecord(int(row[0]), row[1], row[2], json.loads(row[3]), row[4],
                        None if row[5] is None else json.loads(row[5]), None if row[6] is None else json.loads(row[6]))
