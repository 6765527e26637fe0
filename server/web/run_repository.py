"""The stored runs as the web process reads them (the rig process is the only writer): listing
and reading runs, their documents and windows, the rig-level events, and every download (CSV and
MAT streamed from SQLite in batches, MCAP, the PDF and JSON reports). One shared read-only
connection for short reads; a private one for each long read, so that a download never holds
up listing and polling."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ppam_core.config import ExperimentConfig
from ppam_core.records import COLUMNS
from server.heap import return_freed_heap
from server.runs.document import RunDocument, config_as_stored, load_run_document
from server.runs.export import GAIN_COLUMNS, csv_chunks, gain_schedule, with_gains
from server.runs.mat_export import mat_chunks, small_variables_mat
from server.runs.mcap_export import mcap_bytes
from server.runs.report import report_json_text
from server.runs.storage import DB_FILE, TERMINAL_STATUSES, RunStore
from server.web.errors import NotFound


@dataclass(frozen=True)
class Download:
    filename: str
    media_type: str
    body: Iterator[bytes]


REPORT_MAX_ROWS = 20_000  # points per plotted line in a PDF report: more than a page can show

# kind -> (file name, media type) of a run's downloads
DOWNLOADS = {
    "csv": ("run{run_id}.csv", "text/csv"),
    "mat": ("run{run_id}.mat", "application/x-matlab-data"),
    "mcap": ("run{run_id}.mcap", "application/octet-stream"),
    "pdf": ("run{run_id}_report.pdf", "application/pdf"),
    "json": ("run{run_id}_report.json", "application/json"),
}


class RunRepository:
    """`data_dir`'s runs.sqlite, read-only."""

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = Path(data_dir)
        self._store: RunStore | None = None
        self._store_lock = threading.Lock()
        self._render_lock = threading.Lock()  # one PDF report at a time (matplotlib is memory-hungry)

    def store(self) -> RunStore | None:
        """Read-only: the rig process is the only writer (it creates the file)."""
        with self._store_lock:
            if self._store is None and (self.data_dir / DB_FILE).exists():
                self._store = RunStore.in_dir(self.data_dir, readonly=True)
            return self._store

    def list_runs(self, limit: int = 100) -> list[dict]:
        st = self.store()
        if st is None:
            return []
        with self._store_lock:
            return [_run_view(r.as_dict(), with_config=False) for r in st.list_runs(limit)]

    def _run_record(self, run_id: int) -> tuple[RunStore, Any]:
        """The shared store and the run's record, or NotFound."""
        st = self.store()
        rec = None
        if st is not None:
            with self._store_lock:
                rec = st.get_run(run_id)
        if rec is None:
            raise NotFound(f"no run {run_id}")
        return st, rec

    def get_run(self, run_id: int) -> dict:
        st, rec = self._run_record(run_id)
        view = _run_view(rec.as_dict(), with_config=True)
        with self._store_lock:
            view["samples"] = st.sample_count(run_id)
            view["events"] = [{"t_s": e.t_s, "wall": e.wall, "kind": e.kind, "detail": e.detail}
                              for e in st.events(run_id)]
        return view

    def rig_events(self, limit: int = 100) -> list[dict]:
        """The newest `limit` rig-level events (those written while no run was active), oldest first."""
        st = self.store()
        if st is None:
            return []
        with self._store_lock:
            events = st.events(None)[-limit:]
        return [{"t_s": e.t_s, "wall": e.wall, "kind": e.kind, "detail": e.detail} for e in events]

    def _reader(self) -> RunStore:
        """A private read-only connection: a long read (download, report) never holds the shared
        store's lock, so listing and polling go on meanwhile."""
        if not (self.data_dir / DB_FILE).exists():
            raise NotFound("no runs yet")
        return RunStore.in_dir(self.data_dir, readonly=True)

    def run_document(self, run_id: int, max_rows: int | None = None) -> RunDocument:
        """The whole run in memory; with `max_rows`, every k-th tick (see load_run_document)."""
        st = self._reader()
        try:
            doc = load_run_document(st, run_id, max_rows)
        finally:
            st.close()
        if doc is None:
            raise NotFound(f"no run {run_id}")
        return doc

    def run_rows(self, run_id: int, t0_s: float | None = None, t1_s: float | None = None) -> tuple[float, np.ndarray]:
        """(sample time, the stored rows covering [t0, t1]) of a run, reading only the chunks
        that overlap the window (a zoom into a 600 s run reads a few of its 6000 chunks)."""
        st, rec = self._run_record(run_id)
        ts = float(rec.config.get("controller", {}).get("sample_time_s", ExperimentConfig().controller.sample_time_s))
        lo = 0 if t0_s is None else max(0, int(t0_s / ts) - 1)
        hi = 2**62 if t1_s is None else int(t1_s / ts) + 2
        with self._store_lock:
            return ts, st.read_samples(run_id, lo, hi)

    def report_pdf(self, run_id: int) -> bytes:
        """The energy report, rendered one at a time, from at most REPORT_MAX_ROWS ticks."""
        from server.runs.report_pdf import report_pdf  # matplotlib: loaded by the first PDF, not at every start

        with self._render_lock:
            try:
                return report_pdf(self.run_document(run_id, max_rows=REPORT_MAX_ROWS))
            finally:
                return_freed_heap()

    def download(self, run_id: int, kind: str) -> Download:
        """One run's file of `kind` (DOWNLOADS), the one path of the HTTP downloads and the
        dashboard's: its name, media type and body in pieces (CSV and MAT streamed from SQLite)."""
        name, media_type = DOWNLOADS[kind]
        if kind == "csv":
            body = self.csv_stream(run_id)
        elif kind == "mat":
            body = self.mat_stream(run_id)
        elif kind == "pdf":
            body = iter((self.report_pdf(run_id),))
        elif kind == "mcap":
            body = iter((mcap_bytes(self.run_document(run_id)),))
        else:  # the report states no samples, only their count
            body = iter((report_json_text(self.run_document(run_id, max_rows=1)).encode(),))
        return Download(name.format(run_id=run_id), media_type, body)

    def _stream(self, run_id: int, pieces: Callable[[RunStore], Iterator[bytes]]) -> Iterator[bytes]:
        """NotFound now (before a response starts); then the pieces, read from one snapshot."""
        st = self._reader()
        try:
            if st.get_run(run_id) is None:
                raise NotFound(f"no run {run_id}")
        except BaseException:
            st.close()
            raise
        st.begin_snapshot()

        def gen() -> Iterator[bytes]:
            try:
                yield from pieces(st)
            finally:
                st.close()
                return_freed_heap()
        return gen()

    @staticmethod
    def _gain_schedule(st: RunStore, run_id: int) -> np.ndarray:
        rec = st.get_run(run_id)
        events = [{"kind": e.kind, "t_s": e.t_s, "detail": e.detail} for e in st.events(run_id)]
        return gain_schedule(config_as_stored(rec.config)[0], events)

    def csv_stream(self, run_id: int) -> Iterator[bytes]:
        """data.csv (samples, then kp, kd, ki in force) in pieces of ~256 kB, straight from SQLite."""
        def pieces(st: RunStore) -> Iterator[bytes]:
            schedule = self._gain_schedule(st, run_id)
            batches = (with_gains(b, schedule) for b in st.iter_samples(run_id))
            return (t.encode() for t in csv_chunks(COLUMNS + GAIN_COLUMNS, batches))
        return self._stream(run_id, pieces)

    def mat_stream(self, run_id: int) -> Iterator[bytes]:
        """data.mat in pieces (server.runs.mat_export): one column element per pass over the samples."""
        def pieces(st: RunStore) -> Iterator[bytes]:
            rec = st.get_run(run_id)
            summary = rec.summary
            if summary is None and rec.status in TERMINAL_STATUSES:
                with self._render_lock:  # re-evaluated over every recorded tick: a whole run in memory
                    summary = self.run_document(run_id).summary
            schedule = self._gain_schedule(st, run_id)
            small = small_variables_mat(rec.id, rec.status, config_as_stored(rec.config)[0], summary, schedule)
            yield from mat_chunks(small, COLUMNS + GAIN_COLUMNS, st.sample_count(run_id),
                                  lambda: (with_gains(b, schedule) for b in st.iter_samples(run_id)))
        return self._stream(run_id, pieces)

    def close_store(self) -> None:
        with self._store_lock:
            if self._store is not None:
                self._store.close()
                self._store = None


def ended_by(rec: dict) -> str | None:
    """What ended a finished run: `completed`, `stopped` (an operator), `failed` (a loop error),
    a trip's reason (`estop`, `shutdown`, `storage_error`, `overpressure`, ...), or
    `controller_lost` for a run its rig process never finished (killed, power cut)."""
    stop = rec.get("stop")
    return None if stop is None else stop["reason"]


def _run_view(rec: dict, with_config: bool) -> dict:
    view = {k: rec[k] for k in ("id", "created", "ended", "backend", "status")}
    view["kind"] = (rec.get("summary") or {}).get("kind") or "run"
    view["series"] = (rec.get("summary") or {}).get("series")
    view["ended_by"] = ended_by(rec)
    view["stop"] = rec.get("stop")
    if rec["status"] in TERMINAL_STATUSES:
        view["summary"] = rec.get("summary")
        view["loop"] = rec.get("loop")
    if with_config:
        view["config"] = rec["config"]
    return view
