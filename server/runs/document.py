"""One run as the web process reads it: configuration + samples + events (DESIGN.md, Bluesky's
run documents), assembled from the controller's RunStore, ready for reports and exports.

The energy summary of a finished run is the controller's; for a run that ended early (aborted,
failed) it is re-evaluated by ppam_core over the samples that were recorded, so a report of an
e-stopped run still says what the recorded part cost.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import ValidationError

from ppam_core.config import ExperimentConfig
from ppam_core.records import COLUMNS
from ppam_core.simulate import recorded_summary
from server.runs.storage import TERMINAL_STATUSES


@dataclass(frozen=True)
class RunDocument:
    id: int
    status: str
    backend: str
    created: str
    ended: str | None
    config: ExperimentConfig
    rows: np.ndarray  # (ticks, len(COLUMNS))
    summary: dict[str, Any] | None = None
    loop: dict[str, Any] | None = None
    stop: dict[str, Any] | None = None  # how it ended (server/runs/stop_document.py)
    lateness_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    events: list[dict[str, Any]] = field(default_factory=list)
    columns: tuple[str, ...] = COLUMNS
    versions: dict[str, Any] = field(default_factory=dict)  # software that recorded it: ppam, git, python, ...
    stored_columns: tuple[str, ...] = COLUMNS  # the layout it was recorded in
    config_stored: dict[str, Any] = field(default_factory=dict)  # exactly as stored
    config_problems: list[str] = field(default_factory=list)  # keys today's schema no longer takes
    samples: int | None = None  # ticks stored; None: all of them are in `rows`
    stride: int = 1  # `rows` holds every stride-th tick (reports of long runs)

    def column(self, name: str) -> np.ndarray:
        return self.rows[:, self.columns.index(name)]

    def metadata(self) -> dict[str, Any]:
        return {"id": self.id, "status": self.status, "backend": self.backend, "created": self.created,
                "ended": self.ended, "samples": self.stored_samples}

    @property
    def stored_samples(self) -> int:
        return int(self.rows.shape[0]) if self.samples is None else self.samples


def summary_of_recorded(cfg: ExperimentConfig, rows: np.ndarray, accumulators: np.ndarray) -> dict[str, Any] | None:
    """Energy/tracking/p_s over what was recorded, by ppam_core's own evaluation; None when the
    recording ends before the energy window starts."""
    figures = recorded_summary(cfg, rows, accumulators)
    return None if figures is None else {**figures, "partial": True}


def load_run_document(store: Any, run_id: int, max_rows: int | None = None) -> RunDocument | None:
    """Read one run from a server.runs.storage.RunStore (read-only use). With `max_rows`, a run
    with more ticks keeps every k-th one in `rows` (k the smallest stride that fits), the loop
    timing of every tick, and its stored summary: bounded memory for reports of long runs."""
    rec = store.get_run(run_id)
    if rec is None:
        return None
    cfg, problems = config_as_stored(rec.config)
    summary = rec.summary
    needs_summary = summary is None and rec.status in TERMINAL_STATUSES
    count = store.sample_count(run_id)
    stride = 1 if max_rows is None or count <= max_rows else -(-count // max_rows)
    if stride == 1 or needs_summary:  # the summary is evaluated over every recorded tick
        rows = store.read_samples(run_id)
        extras = store.read_extras(run_id)
        lateness_s, compute_s = extras.lateness_s, extras.compute_s
        if needs_summary:
            summary = summary_of_recorded(cfg, rows, extras.accumulators)
        rows = rows[::stride].copy() if stride > 1 else rows
    else:
        rows = _every(store.iter_samples(run_id), stride)
        timing = np.vstack([b[:, -2:].copy() for b in store.iter_extras(run_id)] or [np.zeros((0, 2))])
        lateness_s, compute_s = timing[:, 0].copy(), timing[:, 1].copy()
    events = [{"id": e.id, "t_s": e.t_s, "wall": e.wall, "kind": e.kind, "detail": e.detail}
              for e in store.events(run_id)]
    return RunDocument(
        id=rec.id, status=rec.status, backend=rec.backend, created=rec.created, ended=rec.ended,
        config=cfg, rows=rows, summary=summary, loop=rec.loop, stop=rec.stop, lateness_s=lateness_s,
        compute_s=compute_s, events=events, stored_columns=store.stored_columns(run_id),
        config_stored=rec.config, config_problems=problems, samples=count, stride=stride, versions=rec.versions,
    )


def _every(batches: Any, stride: int) -> np.ndarray:
    """Ticks 0, stride, 2*stride, ... of a run given in batches."""
    kept, seen = [], 0
    for b in batches:
        first = (-seen) % stride
        kept.append(b[first::stride].copy())
        seen += b.shape[0]
    return np.vstack(kept) if kept else np.zeros((0, len(COLUMNS)))


def config_as_stored(stored: dict[str, Any]) -> tuple[ExperimentConfig, list[str]]:
    """The stored configuration read with today's schema. A run stored by an older version may
    hold keys the schema no longer takes: those keys (only) fall back to today's defaults, and
    each is reported (`key = value: why`), never silently replaced."""
    doc = json.loads(json.dumps(stored))
    problems: list[str] = []
    for _ in range(50):
        try:
            return ExperimentConfig.model_validate(doc), problems
        except ValidationError as exc:
            for err in exc.errors():
                loc = [p for p in err["loc"] if isinstance(p, str)]
                node = doc
                for part in loc[:-1]:
                    node = node.get(part, {}) if isinstance(node, dict) else {}
                if isinstance(node, dict) and loc and loc[-1] in node:
                    value = node.pop(loc[-1])
                    problems.append(f"{'.'.join(loc)} = {value!r}: {err['msg']} (stored by an older version; "
                                    "today's default used)")
                elif not loc:  # the document as a whole is unreadable
                    problems.append(f"configuration: {err['msg']} (stored by an older version; defaults used)")
                    return ExperimentConfig(), problems
    return ExperimentConfig(), problems
