"""Where a series stands: its next run from the runs it counted so far, and what a run measured.

Pure functions of the plan and the stored runs: the rig service, a resumed series and the web
process's progress view all read the same answer from the same rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ppam_core.tuner import Search, Trial
from server.runs.series_store import SeriesRun
from server.series.plan import SeriesPlan


@dataclass(frozen=True)
class NextRun:
    index: int  # the plan's run number
    point: int  # which point of the grid (a tune: whose search)
    values: dict[str, float]


def objective_of(summary: dict | None, objective: str) -> float | None:
    """The run's objective per period over its energy window (None: it ended before the window)."""
    energy = (summary or {}).get("energy")
    if not energy:
        return None
    per = energy["per_period"]
    if objective == "valve_action_ms":
        return float(per["valve_in_ms"]["total"] + per["valve_out_ms"]["total"])
    return float(per[objective]["total"])


def tracking_of(summary: dict | None) -> float | None:
    tracking = (summary or {}).get("tracking")
    return None if not tracking else float(tracking["rms_error_deg"])


def search_of(plan: SeriesPlan) -> Search:
    lo, hi = plan.tune[plan.tune_key]  # type: ignore[index]
    return Search(lo, hi, plan.resolution, plan.max_runs)


def trials_of(plan: SeriesPlan, runs: list[SeriesRun], point: int) -> list[Trial]:
    key = plan.tune_key
    limit = plan.tracking_max_deg
    return [Trial(r.values[key], r.objective if r.objective is not None else float("inf"),  # type: ignore[index]
                  limit is None or (r.tracking_rms_deg is not None and r.tracking_rms_deg <= limit))
            for r in runs if r.counted and r.point == point]


def next_run(plan: SeriesPlan, runs: list[SeriesRun]) -> NextRun | None:
    """The next run to make, None when the series is complete."""
    counted = [r for r in runs if r.counted]
    if plan.kind == "grid":
        done = {r.index for r in counted}
        per_point = plan.repeat
        for index, values in enumerate(plan.grid_runs()):
            if index not in done:
                return NextRun(index, index // per_point, values)
        return None
    for point, fixed in enumerate(plan.points()):
        value = search_of(plan).next_value(trials_of(plan, runs, point))
        if value is not None:
            return NextRun(len(counted), point, {**fixed, plan.tune_key: value})  # type: ignore[dict-item]
    return None


def optimum_document_of_point(plan: SeriesPlan, runs: list[SeriesRun], point: int) -> dict[str, Any] | None:
    """A tune's search result at one grid point (None before its first run)."""
    o = search_of(plan).optimum(trials_of(plan, runs, point))
    if o is None:
        return None
    key = plan.tune_key
    return {"values": {**plan.points()[point], key: o.value}, "objective": o.objective,
            "uncertainty": {key: o.value_uncertainty, "objective": o.objective_uncertainty},
            "feasible": o.feasible, "n_runs": o.n_runs}
