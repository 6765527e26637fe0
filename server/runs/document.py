"""One run as the web process reads it: configuration + samples + events (DESIGN.md, Bluesky's
run documents), assembled from the controller's RunStore, ready for reports and exports.

The energy summary of a finished run is the controller's; for a run that ended early (aborted,
failed) it is re-evaluated by ppam_core over the samples that were recorded, so a report of an
e-stopped run still says what the recorded part cost.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppam_core.config import ConfigError, ExperimentConfig, build_config
from ppam_core.simulate import COLUMNS, evaluate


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
    lateness_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    events: list[dict[str, Any]] = field(default_factory=list)
    columns: tuple[str, ...] = COLUMNS
    versions: dict[str, Any] = field(default_factory=dict)  # software that recorded it: ppam, git, python, ...

    def column(self, name: str) -> np.ndarray:
        return self.rows[:, self.columns.index(name)]

    def metadata(self) -> dict[str, Any]:
        return {"id": self.id, "status": self.status, "backend": self.backend, "created": self.created,
                "ended": self.ended, "samples": int(self.rows.shape[0])}


def summary_of_recorded(cfg: ExperimentConfig, rows: np.ndarray, accumulators: np.ndarray) -> dict[str, Any] | None:
    """Energy/tracking/p_s over what was recorded, by ppam_core's own evaluation; None when the
    recording ends before the energy window starts."""
    ts = cfg.controller.sample_time_s
    if rows.shape[0] == 0 or rows[-1, 0] + ts <= cfg.energy.start_s:
        return None
    energy, rms, mx, ps_mean = evaluate(cfg, rows, accumulators, ts)
    return {"energy": energy.as_dict(), "tracking": {"rms_error_deg": rms, "max_error_deg": mx},
            "ps": {"mean_nm": ps_mean}, "partial": True}


def load_run_document(store: Any, run_id: int) -> RunDocument | None:
    """Read one run from a server.runs.storage.RunStore (read-only use)."""
    rec = store.get_run(run_id)
    if rec is None:
        return None
    try:
        cfg = build_config(rec.config)
    except ConfigError:  # a run stored by an older schema: show it with today's defaults
        cfg = ExperimentConfig()
    rows = store.read_samples(run_id)
    extras = store.read_extras(run_id)
    summary = rec.summary
    if summary is None and rec.status in ("aborted", "failed", "done"):
        summary = summary_of_recorded(cfg, rows, extras.accumulators)
    events = [{"id": e.id, "t_s": e.t_s, "wall": e.wall, "kind": e.kind, "detail": e.detail}
              for e in store.events(run_id)]
    return RunDocument(
        id=rec.id, status=rec.status, backend=rec.backend, created=rec.created, ended=rec.ended,
        config=cfg, rows=rows, summary=summary, loop=rec.loop, lateness_s=extras.lateness_s,
        compute_s=extras.compute_s, events=events, versions=rec.versions,
    )
