"""/api/series: a series of runs on the rig (docs/series.md) — start, follow, cancel, resume,
and its result as JSON, CSV or PNG."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Path, Query
from fastapi.responses import Response

from server.series.plan import SeriesPlan
from server.series.result import curve_from, result_csv, result_png
from server.web import series_service as series
from server.web.deps import CONTROL, EXPENSIVE_READ, RUN_READ, AuthFirstRoute, Lab, Operator, error_responses

SeriesId = Annotated[int, Path(ge=1, le=2**62, description="series id")]
SeriesBody = Annotated[SeriesPlan, Body(
    description="`config` is a partial configuration over the current one, as for POST /api/runs; each "
                "varied key's values are checked against that key's own range (422 naming it).",
    examples=[{"kind": "tune", "tune": {"controller.ps_nm": [6, 52]}, "objective": "exergy_in_j",
               "config": {"trajectory": {"frequency_hz": 1.75}}}])]


def series_router() -> APIRouter:
    router = APIRouter(route_class=AuthFirstRoute, tags=["series"])

    @router.post("/api/series", status_code=201, responses=CONTROL)
    def start_series(svc: Lab, who: Operator, body: SeriesBody) -> dict:
        """Validate the whole plan (422 naming each bad key, range or type), then start it; 409
        while another activity runs or the e-stop is latched. Other activities are refused while
        it runs."""
        series_id = series.start_series(svc, body.model_dump(mode="json"), who)
        return {"id": series_id, **series.get_series(svc, series_id)}

    @router.get("/api/series", responses=error_responses(422))
    def list_series(svc: Lab, limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[dict]:
        """Every series, newest first, with its progress."""
        return series.list_series(svc, limit)

    @router.get("/api/series/{series_id}", responses=RUN_READ)
    def get_series(svc: Lab, series_id: SeriesId) -> dict:
        """Status (running|stopped|cancelled|done|failed) and its cause, progress n/N, ETA, every
        run it made (its values, objective, tracking) and the optimum so far."""
        return series.get_series(svc, series_id)

    @router.post("/api/series/{series_id}/cancel", responses={**CONTROL, **error_responses(404)})
    def cancel_series(svc: Lab, who: Operator, series_id: SeriesId) -> dict:
        """The current run ends `done` (its data kept) and the series `cancelled` (not resumable)."""
        series.cancel_series(svc, series_id, who)
        return {"cancelling": series_id}

    @router.post("/api/series/{series_id}/resume", responses={**CONTROL, **error_responses(404)})
    def resume_series(svc: Lab, who: Operator, series_id: SeriesId) -> dict:
        """Continue a stopped series (a trip after its reset, Ctrl-C, a restart) with the runs it
        has not made."""
        series.resume_series(svc, series_id, who)
        return {"resuming": series_id}

    @router.get("/api/series/{series_id}/result.json", responses=EXPENSIVE_READ)
    def result_json(svc: Lab, who: Operator, series_id: SeriesId) -> dict:
        """Per point of the fixed keys: the objective against the varied key (mean, spread over
        repeats), the optimum, the offline curves of the nominal and the configured model, (3.13)."""
        return series.series_result(svc, series_id)

    @router.get("/api/series/{series_id}/result.csv", response_class=Response, responses=EXPENSIVE_READ)
    def result_csv_route(svc: Lab, who: Operator, series_id: SeriesId) -> Response:
        doc = series.series_result(svc, series_id)
        return Response(result_csv([curve_from(c) for c in doc["curves"]]), media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="series_{series_id}.csv"'})

    @router.get("/api/series/{series_id}/result.png", response_class=Response, responses=EXPENSIVE_READ)
    def result_png_route(svc: Lab, who: Operator, series_id: SeriesId) -> Response:
        return Response(result_png(series.series_result(svc, series_id)), media_type="image/png")

    return router
