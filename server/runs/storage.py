"""Run storage in SQLite (WAL): a run is its configuration + its samples + its events, kept
together (Bluesky's run documents in miniature).

Tables
- runs(id, created, ended, backend, config JSON, versions JSON, status, summary JSON, loop JSON,
  columns JSON, stop JSON) with status in queued|running|done|aborted|failed; `columns` names the
  run's sample columns with their units (ppam_core.records), so a run keeps its own layout; `stop`
  is how it ended (server/runs/stop_document.py), written once by `end_run`, its status with it;
- samples(run_id, chunk, tick0, n, data BLOB, extra BLOB): one row per chunk of <= 100 ms of
  ticks. `data` is the chunk's (n, len(columns)) float64 array in the run's column layout;
  `extra` is (n, len(EXTRA_COLUMNS)): the air/exergy accumulators at the end of each
  tick (plant layout, zero at the run's start) and the tick's timing;
- events(id, run_id or NULL for rig-level events, t_s, wall, kind, detail JSON);
- series and series_runs: a series' plan and progress (server/runs/series_store.py).

Only the rig process writes (through StoreWriter, one thread, one transaction per
chunk); any process may read at the same time (WAL). `RunStore.read_samples(id)` returns the
whole run as one array; `iter_samples` / `iter_extras` yield it in bounded batches (downloads
of a 600 s run at 1 ms are 96 MB of samples: they are streamed, not assembled).

A write that fails (a full disk, an I/O error) puts the writer in the failed state: its owner is
told at once (the rig service trips, so the run ends in the safe state), samples are dropped
from then on, and status changes and events are kept in memory, in order, and written when the
disk takes them again (retried every RETRY_S, then a `storage_recovered` event ends the state).
"""

from __future__ import annotations

import json
import sqlite3
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from ppam_core.records import COLUMN_SPECS, COLUMNS, LEGACY_COLUMNS, to_current_layout
from server.datadir import StartRefused
from server.runs.series_store import SERIES_SCHEMA, SeriesTables
from server.runs.stop_document import StopDocument, lost, stop_from_legacy

DB_FILE = "runs.sqlite"
BATCH_ROWS = 8192  # rows per batch of iter_samples: ~1.3 MB of samples
RunStatus = Literal["queued", "running", "done", "aborted", "failed"]
STATUSES: tuple[str, ...] = get_args(RunStatus)
TERMINAL_STATUSES = ("done", "aborted", "failed")  # a run in these has ended and will not change
ACCUMULATOR_COLUMNS = ("air_in1_kg", "air_ex1_kg", "air_in2_kg", "air_ex2_kg",
                       "exergy_in1_j", "exergy_ex1_j", "exergy_in2_j", "exergy_ex2_j")
EXTRA_COLUMNS = ACCUMULATOR_COLUMNS + ("lateness_s", "compute_s")
N_COLUMNS, N_EXTRA = len(COLUMNS), len(EXTRA_COLUMNS)
WRITES = frozenset({"create_run", "set_status", "end_run", "add_event", "abort_unfinished", "append_chunk", "create_series",
                    "set_series", "add_series_run", "stop_unfinished_series"})
# never dropped: kept in memory until the disk takes them
KEPT = frozenset({"set_status", "end_run", "add_event", "set_series", "add_series_run"})
STORAGE_ERRORS = (sqlite3.OperationalError, OSError)  # full disk, I/O error, file too large
RETRY_S = 1.0
# Disk use of a run: its sample and extra columns as float64, in SQLite pages: the database
# grew by 1.13x the raw bytes (measured: 3842 ticks, 0.95 MB raw, +1.08 MB), 1.25x allowed.
# While it runs, the WAL holds the newest pages on top, up to the auto-checkpoint (1000 pages).
STORED_BYTES_PER_VALUE = 8 * 1.25
WAL_MAX_BYTES = 1000 * 4096 + 256 * 1024
RUN_MARGIN_BYTES = 256 * 1024  # events, status, the run's row


class StorageError(RuntimeError):
    """The data directory cannot be written (full disk, I/O error): HTTP 507."""


def estimated_run_bytes(ticks: int) -> int:
    """What a run of `ticks` ticks adds to the data directory (checked against the free space)."""
    data = ticks * (N_COLUMNS + N_EXTRA) * STORED_BYTES_PER_VALUE
    return int(data + min(data, WAL_MAX_BYTES) + RUN_MARGIN_BYTES)

SCHEMA = f"""
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    created TEXT NOT NULL,
    ended TEXT,
    backend TEXT NOT NULL,
    config TEXT NOT NULL,
    versions TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN {STATUSES!r}),
    summary TEXT,
    loop TEXT,
    columns TEXT,
    stop TEXT
);
CREATE TABLE IF NOT EXISTS samples (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    chunk INTEGER NOT NULL,
    tick0 INTEGER NOT NULL,
    n INTEGER NOT NULL,
    data BLOB NOT NULL,
    extra BLOB NOT NULL,
    PRIMARY KEY (run_id, chunk)
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id INTEGER REFERENCES runs(id),
    t_s REAL,
    wall TEXT NOT NULL,
    kind TEXT NOT NULL,
    detail TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS events_run ON events(run_id);
""" + SERIES_SCHEMA


def check_database(path: Path) -> list[str]:
    """`PRAGMA quick_check` of an existing database (plus "not a database" and the like): the
    problems found, [] when it is sound or does not exist yet. Reads the whole file once (about
    0.1 s per 100 MB)."""
    if not Path(path).exists():
        return []
    try:
        db = sqlite3.connect(path, timeout=5.0)  # read-write: a WAL left by a crash is replayed as on any open
        try:
            rows = [r[0] for r in db.execute("PRAGMA quick_check(20)")]
        finally:
            db.close()
    except sqlite3.DatabaseError as exc:
        return [f"{type(exc).__name__}: {exc}"]
    if rows == ["ok"]:
        return []
    lines = [line.strip() for row in rows for line in str(row).splitlines()]
    return [line for line in lines if line and not line.startswith("***")]


def damaged_message(path: Path, problems: list[str], refused: bool = True) -> str:
    """What is wrong and how to recover; `refused`: said by a service that did not start."""
    data_dir = Path(path).parent
    shown = "; ".join(problems[:3]) + (f" (and {len(problems) - 3} more)" if len(problems) > 3 else "")
    return (f"{path} is damaged (PRAGMA quick_check: {shown}).{' Nothing was started.' if refused else ''} "
            f"To recover: stop every "
            f"ppam process on {data_dir}, then run `ppam db recover --data {data_dir}`: it moves the damaged "
            f"file aside and copies the runs that still read into a fresh {DB_FILE}.")


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime()) + f".{int(time.time() * 1000) % 1000:03d}"


@dataclass(frozen=True)
class RunRecord:
    id: int
    created: str
    ended: str | None
    backend: str
    config: dict
    versions: dict
    status: str
    summary: dict | None
    loop: dict | None
    stop: dict | None = None  # how it ended (server/runs/stop_document.py); None until it has

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class EventRecord:
    id: int
    run_id: int | None
    t_s: float | None
    wall: str
    kind: str
    detail: dict


@dataclass(frozen=True)
class RunExtras:
    accumulators: np.ndarray  # (n + 1, 8): at the start of tick 0 (zero) and after every tick
    lateness_s: np.ndarray  # (n,) tick start minus its deadline
    compute_s: np.ndarray  # (n,) read -> write time


class RunStore(SeriesTables):
    """One SQLite connection. Open it read-only in any process that only reads (the web)."""

    def __init__(self, path: Path | str, readonly: bool = False):
        self.path = Path(path)
        self.readonly = readonly
        if readonly:
            self._db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, check_same_thread=False, timeout=5.0)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            problems = check_database(self.path)
            if problems:
                raise StartRefused(damaged_message(self.path, problems))
            self._db = sqlite3.connect(self.path, check_same_thread=False, timeout=5.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            # NORMAL in WAL: a commit survives a process crash; a power cut may lose the last
            # commits but never corrupts the database.
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(SCHEMA)
            have = {r[1] for r in self._db.execute("PRAGMA table_info(runs)")}
            if "columns" not in have:
                self._db.execute("ALTER TABLE runs ADD COLUMN columns TEXT")  # a database from before layouts were kept
            if "stop" not in have:  # a database from before stop documents: each ended run gets its own
                self._db.execute("ALTER TABLE runs ADD COLUMN stop TEXT")
                for run_id, status, summary in self._db.execute(
                        "SELECT id, status, summary FROM runs WHERE status IN ('done', 'aborted', 'failed')").fetchall():
                    stop = stop_from_legacy(status, None if summary is None else json.loads(summary))
                    self._db.execute("UPDATE runs SET stop = ? WHERE id = ?", (json.dumps(stop), run_id))
            self._db.commit()
        self._stop_column: str | None = None  # found at the first read (the writer may still be creating the tables)

    @classmethod
    def in_dir(cls, data_dir: Path | str, readonly: bool = False) -> RunStore:
        return cls(Path(data_dir) / DB_FILE, readonly=readonly)

    def close(self) -> None:
        self._db.close()

    def begin_snapshot(self) -> None:
        """From the next read on, this connection sees one state of the database (a read
        transaction, until close): a streamed download of a running run stays consistent."""
        self._db.execute("BEGIN")

    # -- runs ---------------------------------------------------------------------------------
    def create_run(self, config: dict, versions: dict, backend: str, status: str = "queued") -> int:
        cur = self._db.execute(
            "INSERT INTO runs (created, backend, config, versions, status, columns) VALUES (?, ?, ?, ?, ?, ?)",
            (_now(), backend, json.dumps(config), json.dumps(versions), status,
             json.dumps([{"name": c.name, "unit": c.unit} for c in COLUMN_SPECS])),
        )
        self._db.commit()
        return int(cur.lastrowid)

    def set_status(self, run_id: int, status: str, summary: dict | None = None, loop: dict | None = None,
                   wall: str | None = None) -> None:
        """`wall`: when it happened, if that was earlier than now (a write kept through a full disk)."""
        if status not in STATUSES:
            raise ValueError(f"run status '{status}' not in {STATUSES}")
        ended = (wall or _now()) if status in TERMINAL_STATUSES else None
        self._db.execute(
            "UPDATE runs SET status = ?, ended = COALESCE(?, ended), summary = COALESCE(?, summary), "
            "loop = COALESCE(?, loop) WHERE id = ?",
            (status, ended, None if summary is None else json.dumps(summary),
             None if loop is None else json.dumps(loop), run_id),
        )
        self._db.commit()

    def end_run(self, run_id: int, stop: dict, summary: dict | None = None, loop: dict | None = None,
                wall: str | None = None) -> None:
        """The run's stop document and, with it, its status (written once: a second is ignored)."""
        doc = StopDocument(**stop)
        self._db.execute(
            "UPDATE runs SET status = ?, ended = ?, stop = ?, summary = COALESCE(?, summary), "
            "loop = COALESCE(?, loop) WHERE id = ? AND stop IS NULL",
            (doc.status, wall or _now(), json.dumps(doc.as_dict()), None if summary is None else json.dumps(summary),
             None if loop is None else json.dumps(loop), run_id),
        )
        self._db.commit()

    def _select(self) -> str | None:
        """The runs query, None while the runs table does not exist yet (a read-only look at a file
        its writer is still creating); `stop` read as NULL from a database from before stop documents."""
        if self._stop_column is None:
            columns = {r[1] for r in self._db.execute("PRAGMA table_info(runs)")}
            if not columns:
                return None
            self._stop_column = "stop" if "stop" in columns else "NULL"
        return f"SELECT id, created, ended, backend, config, versions, status, summary, loop, {self._stop_column} FROM runs"

    def get_run(self, run_id: int) -> RunRecord | None:
        query = self._select()
        row = None if query is None else self._db.execute(query + " WHERE id = ?", (run_id,)).fetchone()
        return None if row is None else _run(row)

    def list_runs(self, limit: int = 100) -> list[RunRecord]:
        query = self._select()
        rows = [] if query is None else self._db.execute(query + " ORDER BY id DESC LIMIT ?", (limit,)).fetchall()
        return [_run(r) for r in rows]

    def abort_unfinished(self, reason: str) -> list[int]:
        """Runs left queued/running by a process that died: aborted (stop reason controller_lost),
        with an event saying why."""
        ids = [r[0] for r in self._db.execute("SELECT id FROM runs WHERE status IN ('queued', 'running')")]
        for run_id in ids:
            self._db.execute("UPDATE runs SET status = 'aborted', ended = ?, stop = ? WHERE id = ?",
                             (_now(), json.dumps(lost().as_dict()), run_id))
            self._insert_event(run_id, None, "aborted", {"reason": reason})
        self._db.commit()
        return ids

    # -- samples --------------------------------------------------------------------------------
    def append_chunk(self, run_id: int, chunk: int, tick0: int, rows: np.ndarray, extra: np.ndarray) -> None:
        """One chunk of ticks in one transaction."""
        n = rows.shape[0]
        if rows.shape != (n, N_COLUMNS) or extra.shape != (n, N_EXTRA):
            raise ValueError(f"chunk shapes {rows.shape}, {extra.shape}: expected (n, {N_COLUMNS}), (n, {N_EXTRA})")
        self._db.execute(
            "INSERT INTO samples (run_id, chunk, tick0, n, data, extra) VALUES (?, ?, ?, ?, ?, ?)",
            (run_id, chunk, tick0, n, np.ascontiguousarray(rows, dtype="<f8").tobytes(),
             np.ascontiguousarray(extra, dtype="<f8").tobytes()),
        )
        self._db.commit()

    def _chunks(self, run_id: int, col: str, width: int, tick_from: int = 0, tick_to: int = 2**62) -> np.ndarray:
        blobs = [r[0] for r in self._db.execute(
            f"SELECT {col} FROM samples WHERE run_id = ? AND tick0 + n > ? AND tick0 < ? ORDER BY chunk",
            (run_id, tick_from, tick_to))]
        if not blobs:
            return np.zeros((0, width))
        return np.frombuffer(b"".join(blobs), dtype="<f8").reshape(-1, width)

    def stored_columns(self, run_id: int) -> tuple[str, ...]:
        """The column names the run was recorded with (older runs: the legacy layout)."""
        row = self._db.execute("SELECT columns FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None or row[0] is None:
            return LEGACY_COLUMNS
        return tuple(c["name"] for c in json.loads(row[0]))

    def _iter_chunks(self, run_id: int, col: str, width: int, batch_rows: int) -> Iterator[np.ndarray]:
        cur = self._db.execute(f"SELECT {col}, n FROM samples WHERE run_id = ? ORDER BY chunk", (run_id,))
        blobs: list[bytes] = []
        rows = 0
        for blob, n in cur:
            blobs.append(blob)
            rows += n
            if rows >= batch_rows:
                yield np.frombuffer(b"".join(blobs), dtype="<f8").reshape(-1, width)
                blobs, rows = [], 0
        if blobs:
            yield np.frombuffer(b"".join(blobs), dtype="<f8").reshape(-1, width)

    def iter_samples(self, run_id: int, batch_rows: int = BATCH_ROWS) -> Iterator[np.ndarray]:
        """The run's samples in order, in read-only batches of about `batch_rows` ticks, in
        today's layout as read_samples."""
        stored = self.stored_columns(run_id)
        return (to_current_layout(b, stored) for b in self._iter_chunks(run_id, "data", len(stored), batch_rows))

    def iter_extras(self, run_id: int, batch_rows: int = BATCH_ROWS) -> Iterator[np.ndarray]:
        """The run's EXTRA_COLUMNS rows in order, in batches as iter_samples."""
        return self._iter_chunks(run_id, "extra", N_EXTRA, batch_rows)

    def read_samples(self, run_id: int, tick_from: int = 0, tick_to: int = 2**62) -> np.ndarray:
        """The run's samples, (ticks, len(COLUMNS)), in today's ppam_core.records layout whatever
        layout the run was recorded in; with a tick range, only the chunks that overlap it (whole
        chunks: trim by time)."""
        stored = self.stored_columns(run_id)
        return to_current_layout(self._chunks(run_id, "data", len(stored), tick_from, tick_to), stored)

    def read_extras(self, run_id: int) -> RunExtras:
        ex = self._chunks(run_id, "extra", N_EXTRA)
        acc = np.vstack([np.zeros((1, 8)), ex[:, :8]])
        return RunExtras(acc, ex[:, 8].copy(), ex[:, 9].copy())

    def sample_count(self, run_id: int) -> int:
        row = self._db.execute("SELECT COALESCE(SUM(n), 0) FROM samples WHERE run_id = ?", (run_id,)).fetchone()
        return int(row[0])

    # -- events ----------------------------------------------------------------------------------
    def _insert_event(self, run_id: int | None, t_s: float | None, kind: str, detail: dict[str, Any],
                      wall: str | None = None) -> None:
        self._db.execute(
            "INSERT INTO events (run_id, t_s, wall, kind, detail) VALUES (?, ?, ?, ?, ?)",
            (run_id, t_s, wall or _now(), kind, json.dumps(detail, default=_jsonable)),
        )

    def add_event(self, run_id: int | None, t_s: float | None, kind: str, detail: dict[str, Any] | None = None,
                  wall: str | None = None) -> None:
        self._insert_event(run_id, t_s, kind, detail or {}, wall)
        self._db.commit()

    def rollback(self) -> None:
        self._db.rollback()

    def events(self, run_id: int | None) -> list[EventRecord]:
        if run_id is None:
            rows = self._db.execute("SELECT id, run_id, t_s, wall, kind, detail FROM events WHERE run_id IS NULL ORDER BY id")
        else:
            rows = self._db.execute("SELECT id, run_id, t_s, wall, kind, detail FROM events WHERE run_id = ? ORDER BY id",
                                    (run_id,))
        return [EventRecord(r[0], r[1], r[2], r[3], r[4], json.loads(r[5])) for r in rows]


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _run(row: tuple) -> RunRecord:
    summary = None if row[7] is None else json.loads(row[7])
    stop = json.loads(row[9]) if row[9] is not None else stop_from_legacy(row[6], summary)
    return RunRecord(int(row[0]), row[1], row[2], row[3], json.loads(row[4]), json.loads(row[5]), row[6], summary,
                     None if row[8] is None else json.loads(row[8]), stop)


class StoreWriter:
    """The rig process's single writer: every database write runs, in order, on one
    background thread, so the real-time loop only hands over a chunk (sqlite releases the GIL
    while it writes). `on_failure(error)` is called (on that thread) when writing starts failing."""

    def __init__(self, path: Path | str, on_failure: Callable[[str], None] | None = None):
        self.path = Path(path)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ppam-store")
        self.store: RunStore = self._pool.submit(RunStore, path).result()
        self.on_failure = on_failure
        self.failure: str | None = None  # the first error of the current failed state
        self.dropped_chunks = 0
        self._backlog: list[tuple[str, tuple, dict]] = []  # writer thread only
        self._closed = threading.Event()

    @property
    def pending_writes(self) -> int:
        return len(self._backlog)

    def submit(self, method: str, *args: Any) -> Future:
        return self._pool.submit(self._do, method, args)

    def call(self, method: str, *args: Any, timeout: float = 10.0) -> Any:
        return self.submit(method, *args).result(timeout)

    def _do(self, method: str, args: tuple) -> Any:
        fn = getattr(self.store, method)
        if method not in WRITES:
            return fn(*args)
        if method in KEPT and self._backlog:  # keep the order: behind what is already waiting
            self._keep(method, args)
            self._flush()
            return None
        if method == "append_chunk" and self.failure is not None:
            self.dropped_chunks += 1
            raise StorageError(f"{self.path}: not written ({self.failure})")
        try:
            return fn(*args)
        except STORAGE_ERRORS as exc:
            self.store.rollback()
            self._failed(f"{type(exc).__name__}: {exc}")
            if method in KEPT:
                self._keep(method, args)
                return None
            if method == "append_chunk":
                self.dropped_chunks += 1
            raise StorageError(f"{self.path}: {exc}") from None

    def _keep(self, method: str, args: tuple) -> None:
        self._backlog.append((method, args, {"wall": _now()}))  # stamped now, written later

    def _failed(self, error: str) -> None:
        if self.failure is not None:
            return
        self.failure = error
        threading.Thread(target=self._retry, name="ppam-store-retry", daemon=True).start()
        if self.on_failure is not None:
            self.on_failure(error)

    def _flush(self) -> bool:
        while self._backlog:
            method, args, kwargs = self._backlog[0]
            try:
                getattr(self.store, method)(*args, **kwargs)
            except STORAGE_ERRORS:
                self.store.rollback()
                return False
            self._backlog.pop(0)
        return True

    def _recover(self) -> bool:
        """Write what was kept, then a probe event; True (state cleared) when both went in."""
        if not self._flush():
            return False
        try:
            self.store.add_event(None, None, "storage_recovered", {"error": self.failure,
                                                                    "dropped_chunks": self.dropped_chunks})
        except STORAGE_ERRORS:
            self.store.rollback()
            return False
        self.failure = None
        return True

    def _retry(self) -> None:
        while not self._closed.wait(RETRY_S):
            try:
                if self._pool.submit(self._recover).result():
                    return
            except RuntimeError:  # the pool is shut down
                return

    def close(self) -> None:
        self._closed.set()
        self._pool.submit(self._flush)
        self._pool.submit(self.store.close)
        self._pool.shutdown(wait=True)
        if self._backlog:
            print(f"ppam: {len(self._backlog)} run status/event writes could not be stored in {self.path} "
                  f"({self.failure})", file=sys.stderr, flush=True)
