"""A series as `ppam series --json` prints it and `GET /api/series/{id}` answers: its status,
progress n/N with an ETA, every run it made, and the optimum so far."""

from __future__ import annotations

import time
from typing import Any

from server.runs.series_store import RESUMABLE, SeriesRecord, SeriesRun
from server.series.plan import SeriesPlan
from server.series.progress import next_run


def _epoch(stamp: str | None) -> float | None:
    if not stamp:
        return None
    try:
        return time.mktime(time.strptime(stamp[:19], "%Y-%m-%dT%H:%M:%S")) + float("0" + stamp[19:])
    except ValueError:
        return None


def series_document(rec: SeriesRecord, runs: list[SeriesRun], run_times: dict[int, tuple[str, str | None]]
                    ) -> dict[str, Any]:
    """`run_times`: run id -> (created, ended) from the runs table (for the ETA)."""
    plan = SeriesPlan.model_validate(rec.plan)
    counted = [r for r in runs if r.counted]
    planned = plan.n_planned() if plan.kind == "grid" else len(counted) + (
        0 if next_run(plan, runs) is None else max(1, plan.n_planned() - len(counted)))
    spans = [(s, e) for r in runs if (t := run_times.get(r.run_id)) and (s := _epoch(t[0])) and (e := _epoch(t[1]))]
    per_run_s = None
    if len(spans) >= 1:
        per_run_s = (max(e for _, e in spans) - min(s for s, _ in spans)) / len(spans)
    remaining = max(0, planned - len(counted))
    eta_s = None if rec.status != "running" or per_run_s is None else round(per_run_s * remaining, 1)
    return {
        "series_id": rec.id, "status": rec.status, "kind": plan.kind, "objective": plan.objective,
        "created": rec.created, "updated": rec.updated, "cause": rec.cause, "resumable": rec.status in RESUMABLE,
        "plan": plan.model_dump(mode="json", exclude={"config"}),
        "runs": [{"run_id": r.run_id, "index": r.index, "values": r.values, "objective": r.objective,
                  "tracking_rms_deg": r.tracking_rms_deg, "counted": r.counted} for r in runs],
        "optimum": rec.optimum, "n_runs": len(counted),
        "progress": {"done": len(counted), "planned": planned, "at_most": plan.kind == "tune"},
        "eta_s": eta_s,
    }
