"""The plot workspace (/workspace) and the read endpoints it draws from: the live window of the
current run, a run's samples decimated for display (full resolution when zoomed in), its review
(configuration, energy table, events in words, outcome), comparison with another run or with
the offline simulation of its configuration, and the MCAP download.

The page needs the session cookie (like the dashboard); the JSON reads are open like the other
GET /api/runs routes (observers may look).
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Query, Request, status
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, Response
from pydantic import BaseModel, Field

from server.heap import return_freed_heap
from server.runs.channels import BY_NAME, catalog, channel_values, parse_channels
from server.runs.compare import compare_runs, compare_with_simulation
from server.runs.decimate import minmax, window
from server.runs.document import RunDocument, config_as_stored
from server.runs.events import outcome, timeline
from server.runs.export import config_toml
from server.runs.storage import TERMINAL_STATUSES
from server.runs.tables import energy_rows
from server.web.auth import authenticator
from server.web.deps import EXPENSIVE_READ, RUN_READ, AuthFirstRoute, Lab, Operator, lab_service
from server.web.estop_button import with_estop_button
from server.web.lab_service import Invalid
from server.web.routes.pages import WEB_DIR
from server.web.routes.runs import download
from server.web.schemas import RunId
from server.web.telemetry_hub import WINDOW_CHANNELS

T0 = Annotated[float | None, Query(ge=0, le=1e6, description="window start (s into the run); default: the start")]
T1 = Annotated[float | None, Query(ge=0, le=1e6, description="window end (s), greater than t0; default: the end")]
MaxPoints = Annotated[int, Query(ge=100, le=20000, description="at most this many points per channel; "
                                                               "a window with more samples is min/max decimated")]
_NAME = "(" + "|".join(BY_NAME) + ")"
Channels = Annotated[str | None, Query(max_length=2000, pattern=f"^{_NAME}(,{_NAME})*$",
                                       description="comma-separated channel names (GET /api/channels); default: all")]
# t1 > t0 is a rule across two parameters (422 otherwise), which a schema cannot state
WINDOW_OPERATIONS = (("/api/runs/{run_id}/samples", "get"), ("/api/runs/{run_id}/compare-simulation", "get"))
SIMULATIONS_KEPT = 2  # simulated records kept for zooming (a 600 s run is ~50 MB)


class ChannelInfo(BaseModel):
    name: str
    label: str
    unit: str
    group: str
    color: str = Field(description="its line's colour in the plot workspace (#rrggbb)")
    plot: str | None = Field(description="the title of the default plot that shows it; null: shown only on request")
    desired: bool = Field(description="a reference (drawn dashed), not a measurement")
    drawn_negative: bool = Field(description="drawn below the axis (exhaust valves, so one plot reads inlets and exhausts)")


class SampleWindow(BaseModel):
    run_id: int | None
    t0_s: float
    t1_s: float
    samples_in_window: int = Field(..., description="stored samples between t0 and t1")
    decimated: bool = Field(..., description="true: min/max pairs per bucket; false: every sample")
    t_s: list[float]
    channels: dict[str, list[float | None]]


class LiveWindow(BaseModel):
    run_id: int | None
    t_s: list[float]
    channels: dict[str, list[float | None]]


class TimedEvent(BaseModel):
    t_s: float | None = Field(..., description="s into the run; from the wall clock when `estimated`")
    estimated: bool
    wall: str | None
    kind: str
    category: str = Field(..., description="trip, gain change, stop, valve test, other")
    text: str


class RunReview(BaseModel):
    id: int
    status: str
    outcome: str = Field(..., description="completed, stopped, aborted (cause), failed (error), queued, running")
    created: str
    ended: str | None
    backend: str
    duration_s: float = Field(..., description="recorded time (s)")
    samples: int
    config: dict[str, Any]
    config_notes: list[str] = Field(..., description="keys stored by an older version that today's schema "
                                                     "refuses, each with the default used in its place")
    config_toml: str
    summary: dict[str, Any] | None
    energy_table: list[dict[str, Any]] = Field(..., description="per period, Table 4.2's rows")
    events: list[TimedEvent]
    loop: dict[str, Any] | None


class Comparison(BaseModel):
    model_config = {"extra": "allow"}
    energy: list[dict[str, Any]]
    energy_columns: dict[str, str]
    differences: dict[str, Any] | None


class SimulationComparison(Comparison):
    run_id: int
    run_summary: dict[str, Any] | None
    simulation_summary: dict[str, Any]
    overlay: SampleWindow = Field(..., description="the simulation's channels over the requested window")


def _checked_window(t0: float | None, t1: float | None) -> None:
    if t0 is not None and t1 is not None and t1 <= t0:
        raise Invalid([f"t1 = {t1}: must be greater than t0 = {t0}"])


def sample_window(run_id: int | None, rows: np.ndarray, t0: float | None, t1: float | None, max_points: int,
                  names: tuple[str, ...]) -> dict[str, Any]:
    t_all = rows[:, 0] if rows.shape[0] else np.zeros(0)
    sl = window(t_all, t0, t1)
    part = rows[sl]
    d = minmax(t_all[sl], {n: channel_values(part, n) for n in names}, max_points)
    return {"run_id": run_id, "t0_s": float(t_all[sl][0]) if d.samples_in_window else float(t0 or 0.0),
            "t1_s": float(t_all[sl][-1]) if d.samples_in_window else float(t1 or 0.0),
            "samples_in_window": d.samples_in_window, "decimated": d.decimated, "t_s": d.t_s.tolist(),
            "channels": {n: _floats(v) for n, v in d.values.items()}}


def _floats(v: np.ndarray) -> list[float | None]:
    """JSON has no NaN (e.g. a value the card cannot measure): null, which the plots leave out."""
    if np.isnan(v).any():
        return [None if x != x else x for x in v.tolist()]
    return v.tolist()


def review(run: dict[str, Any], summary: dict[str, Any] | None) -> dict[str, Any]:
    """`run` as LabService.get_run gives it (no samples read); `summary` the stored one or, for a
    run that ended without one, the one evaluated over its recorded samples."""
    cfg, config_notes = config_as_stored(run["config"])
    n = int(run["samples"])
    return {
        "id": run["id"], "status": run["status"], "outcome": outcome(run["status"], run.get("stop"), run["events"]),
        "created": run["created"], "ended": run["ended"], "backend": run["backend"],
        "duration_s": n * cfg.controller.sample_time_s, "samples": n, "config": cfg.model_dump(mode="json"),
        "config_notes": config_notes, "config_toml": config_toml(cfg), "summary": summary,
        "energy_table": [{"label": lab, "muscle1": m1, "muscle2": m2, "total": tot}
                         for lab, m1, m2, tot in energy_rows(summary)],
        "events": timeline(run["events"]), "loop": run.get("loop"),
    }


class _Simulations:
    """The last few simulations of runs' configurations, by run id (a stored run's configuration
    never changes), so that zooming into a comparison does not simulate again."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._kept: OrderedDict[int, tuple[dict[str, Any], np.ndarray]] = OrderedDict()

    def get(self, doc: RunDocument) -> tuple[dict[str, Any], np.ndarray]:
        with self._lock:
            hit = self._kept.get(doc.id)
            if hit is not None:
                self._kept.move_to_end(doc.id)
                return hit
        try:
            result = compare_with_simulation(doc)
        finally:
            return_freed_heap()  # the simulation's passing arrays, not the result kept
        with self._lock:
            self._kept[doc.id] = result
            while len(self._kept) > SIMULATIONS_KEPT:
                self._kept.popitem(last=False)
        return result


def workspace_router() -> APIRouter:
    router = APIRouter(route_class=AuthFirstRoute)
    sims = _Simulations()
    vendor = WEB_DIR / "vendor" / "uplot"
    assets = {"workspace.js": (WEB_DIR / "workspace.js", "text/javascript"),
              "workspace.css": (WEB_DIR / "workspace.css", "text/css"),
              "uPlot.iife.min.js": (vendor / "uPlot.iife.min.js", "text/javascript"),
              "uPlot.min.css": (vendor / "uPlot.min.css", "text/css")}

    @router.get("/workspace", include_in_schema=False)
    def workspace_page(request: Request) -> Response:
        if authenticator(request).principal(request.headers, request.cookies) is None:
            return RedirectResponse("/login", status.HTTP_303_SEE_OTHER)
        page = with_estop_button((WEB_DIR / "workspace.html").read_text(),
                                 lab_service(request).health_cache.get()[0].get("estop_url"))
        return HTMLResponse(page, headers={"Cache-Control": "no-store"})

    @router.get("/workspace/assets/{name}", include_in_schema=False)
    def workspace_asset(name: str) -> Response:
        if name not in assets:  # a fixed list: no path from the request reaches the file system
            return Response(status_code=status.HTTP_404_NOT_FOUND)
        path, media = assets[name]
        return FileResponse(path, media_type=media)

    @router.get("/api/channels", response_model=list[ChannelInfo], tags=["workspace"])
    def channels() -> list[dict]:
        """The plottable channels of a run (names as in the live window), with units and groups."""
        return catalog()

    @router.get("/api/telemetry/window", response_model=LiveWindow, tags=["workspace"])
    def live_window(svc: Lab) -> Response:
        """The telemetry of the current (or last) run the web process holds: its last ~20 s at
        ~50 Hz, so that a plot opened mid-run starts full and can scroll back."""
        run_id, w = svc.hub.window()
        return _json({"run_id": run_id, "t_s": w[:, 0].tolist(),
                      "channels": {name: _floats(w[:, i]) for i, name in enumerate(WINDOW_CHANNELS) if name != "t_s"}})

    @router.get("/api/runs/{run_id}/samples", response_model=SampleWindow, tags=["workspace"], responses=RUN_READ)
    def samples(svc: Lab, run_id: RunId, t0: T0 = None, t1: T1 = None, max_points: MaxPoints = 2000,
                channels: Channels = None) -> Response:
        """The run's channels between t0 and t1: every sample if there are at most `max_points`,
        else min/max decimated (each bucket's extremes, in order), so no peak is lost."""
        _checked_window(t0, t1)
        names = _names(channels)
        _, rows = svc.run_rows(run_id, t0, t1)
        return _json(sample_window(run_id, rows, t0, t1, max_points, names))

    @router.get("/api/runs/{run_id}/review", response_model=RunReview, tags=["workspace"], responses=RUN_READ)
    def run_review(svc: Lab, run_id: RunId) -> dict:
        """What the workspace shows beside a stored run's plots."""
        run = svc.get_run(run_id)
        summary = run.get("summary")
        if summary is None and run["status"] in TERMINAL_STATUSES:
            summary = svc.run_document(run_id).summary  # evaluated over the recorded samples
        return review(run, summary)

    @router.get("/api/runs/{run_id}/events", response_model=list[TimedEvent], tags=["workspace"], responses=RUN_READ)
    def run_events(svc: Lab, run_id: RunId) -> list[dict]:
        """The run's events on its time axis, in words (cheap: no samples are read)."""
        return timeline(svc.get_run(run_id)["events"])

    @router.get("/api/runs/{run_id}/compare-simulation", response_model=SimulationComparison, tags=["workspace"],
             responses=EXPENSIVE_READ)
    def compare_simulation(svc: Lab, who: Operator, run_id: RunId, t0: T0 = None, t1: T1 = None,
                           max_points: MaxPoints = 2000, channels: Channels = None) -> Response:
        """The offline simulation (ppam_core.simulate) of the run's stored configuration: RMS and
        max differences of angle and pressures, per-period air, exergy and valve action side by
        side, and the simulated channels over [t0, t1] for the overlay. Logged-in callers only,
        a few at a time (503 with Retry-After beyond)."""
        _checked_window(t0, t1)
        names = _names(channels)
        with svc.expensive.admitted("a comparison with the simulation"):
            numbers, sim_rows = sims.get(svc.run_document(run_id))
        return _json({**numbers, "overlay": sample_window(None, sim_rows, t0, t1, max_points, names)})

    @router.get("/api/runs/{run_id}/compare/{other_id}", response_model=Comparison, tags=["workspace"],
             responses=EXPENSIVE_READ)
    def compare_two(svc: Lab, who: Operator, run_id: RunId, other_id: RunId) -> dict:
        """Two runs: angle and pressure differences (same sample time), energy side by side.
        Logged-in callers only, a few at a time (503 with Retry-After beyond)."""
        with svc.expensive.admitted("a comparison of two runs"):
            return compare_runs(svc.run_document(run_id), svc.run_document(other_id))

    @router.get("/api/runs/{run_id}/data.mcap", tags=["downloads"], response_class=Response,
             responses={200: {"content": {"application/octet-stream": {}}}, **RUN_READ})
    def data_mcap(svc: Lab, run_id: RunId) -> Response:
        """MCAP (Foxglove, PlotJuggler): a JSON channel per signal group, the events as foxglove.Log."""
        return download(svc.download(run_id, "mcap"))

    return router


def _json(payload: dict[str, Any]) -> Response:
    """Tens of thousands of floats: encoded once by json, not validated item by item against the
    response model (which documents them; test_schema_fuzz checks the answers against it)."""
    return Response(json.dumps(payload, allow_nan=False), media_type="application/json")


def _names(channels: str | None) -> tuple[str, ...]:
    try:
        return parse_channels(channels)
    except ValueError as exc:
        raise Invalid([str(exc)]) from None
