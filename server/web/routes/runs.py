"""/api/runs: start, list, read and stop runs, and download their data and reports."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse

from server.web.deps import CONTROL, EXPENSIVE_READ, RUN_READ, AuthFirstRoute, Lab, Operator, error_responses
from server.web.routes.config import PartialConfig
from server.web.run_repository import Download
from server.web.schemas import RunCreated, RunDetail, RunId, RunStopping, RunView


def runs_router() -> APIRouter:
    router = APIRouter(route_class=AuthFirstRoute)

    @router.post("/api/runs", status_code=201, response_model=RunCreated, tags=["runs"], responses=CONTROL)
    def start_run(svc: Lab, who: Operator, partial: PartialConfig) -> dict:
        """Start a run from the configuration with `partial` applied (for this run only).
        409 while a run or test is active or the e-stop is latched."""
        return {"id": svc.start_run(partial, who, strict=True)}

    @router.get("/api/runs", response_model=list[RunView], tags=["runs"], responses=error_responses(422))
    def list_runs(svc: Lab,
                  limit: Annotated[int, Query(ge=1, le=1000, description="at most this many, newest first")] = 100,
                  ) -> list[dict]:
        return svc.list_runs(limit)

    @router.get("/api/runs/{run_id}", response_model=RunDetail, tags=["runs"], responses=RUN_READ)
    def get_run(svc: Lab, run_id: RunId) -> dict:
        """Status (queued|running|done|aborted|failed), config, events, and the energy summary when ended."""
        return svc.get_run(run_id)

    @router.post("/api/runs/{run_id}/stop", response_model=RunStopping, tags=["runs"],
                 responses={**CONTROL, **error_responses(404)})
    def stop_run(svc: Lab, run_id: RunId, who: Operator) -> dict:
        svc.stop_run(run_id, who)
        return {"stopping": run_id}

    @router.get("/api/runs/{run_id}/data.csv", tags=["downloads"], response_class=Response,
                responses={200: {"content": {"text/csv": {}}}, **RUN_READ})
    def data_csv(svc: Lab, run_id: RunId) -> Response:
        """Streamed from the database in batches: a long run never sits in memory whole."""
        return streamed(svc.download(run_id, "csv"))

    @router.get("/api/runs/{run_id}/data.mat", tags=["downloads"], response_class=Response,
                responses={200: {"content": {"application/x-matlab-data": {}}}, **RUN_READ})
    def data_mat(svc: Lab, run_id: RunId) -> Response:
        """MATLAB 5 file, streamed like data.csv."""
        return streamed(svc.download(run_id, "mat"))

    # One thread renders every report, in turn: waiting requests queue here (not in worker
    # threads), and matplotlib reuses one thread's memory instead of growing one arena per thread.
    pdf_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ppam-report")

    @router.get("/api/runs/{run_id}/report.pdf", tags=["downloads"], response_class=Response,
                responses={200: {"content": {"application/pdf": {}}}, **EXPENSIVE_READ})
    async def report_pdf_route(svc: Lab, who: Operator, run_id: RunId) -> Response:
        """Rendered one at a time (a few queued: 503 with Retry-After beyond); plots of long runs show
        every k-th tick. Logged-in callers only."""
        return download(await svc.expensive.run("a PDF report", pdf_thread, svc.download, run_id, "pdf"))

    @router.get("/api/runs/{run_id}/report.json", tags=["downloads"], response_class=Response,
                responses={200: {"content": {"application/json": {"schema": {"type": "object"}}}}, **RUN_READ})
    def report_json_route(svc: Lab, run_id: RunId) -> Response:
        return download(svc.download(run_id, "json"))

    return router


def download(file: Download) -> Response:
    """A file whose body is small enough to send whole (a report, an MCAP)."""
    return Response(b"".join(file.body), media_type=file.media_type,
                    headers={"Content-Disposition": f'attachment; filename="{file.filename}"'})


def streamed(file: Download) -> StreamingResponse:
    return StreamingResponse(file.body, media_type=file.media_type,
                             headers={"Content-Disposition": f'attachment; filename="{file.filename}"'})
