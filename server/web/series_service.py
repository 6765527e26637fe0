"""The series as the web process serves them: start, cancel and resume through the rig process
(leased and audited like runs), their progress and result read from runs.sqlite."""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any

from ppam_core.config import ConfigError
from server.runs.series_store import SeriesRecord, SeriesRun
from server.runs.storage import RunStore
from server.series.document import series_document
from server.series.plan import SeriesPlan, plan_from_body
from server.series.result import add_offline, curves_of, result_document
from server.web.auth import Principal
from server.web.lab_service import Conflict, Invalid, LabService, NotFound

RESULTS_KEPT = 8  # results with their offline curves, by (series, last change)
_results: OrderedDict[tuple[int, str, int], dict[str, Any]] = OrderedDict()
_results_lock = threading.Lock()


def start_series(svc: LabService, body: dict[str, Any], who: Principal) -> int:
    """`body.config` is a partial configuration over the current one, as for POST /api/runs;
    the whole plan is validated (every value against its range) before anything starts."""
    svc.require_lease(who)
    if not isinstance(body, dict):
        raise Invalid(["the series must be a JSON object"])
    cfg = svc.preview_update(body.get("config") or {}, strict=False)
    try:
        plan = plan_from_body({**body, "config": cfg.model_dump(mode="json")}, {})
    except ConfigError as exc:
        raise Invalid(exc.problems) from None
    svc.refuse_if_busy()
    series_id = int(svc._call(svc.controller.start_series, plan.model_dump(mode="json")))
    svc.audit("start_series", who, series_id=series_id, kind=plan.kind, grid=plan.grid, tune=plan.tune,
              objective=plan.objective, overrides=body.get("config") or {})
    return series_id


def _read(svc: LabService) -> RunStore:
    try:
        return svc._reader()
    except NotFound:
        raise NotFound("no series yet") from None


def _stored(svc: LabService, series_id: int) -> tuple[SeriesRecord, list[SeriesRun], dict]:
    """The series' record, its runs and their times, read on a private connection; NotFound."""
    st = _read(svc)
    try:
        rec = st.get_series(series_id)
        if rec is None:
            raise NotFound(f"no series {series_id}")
        return rec, st.series_runs(series_id), st.series_run_times(series_id)
    finally:
        st.close()


def get_series(svc: LabService, series_id: int) -> dict[str, Any]:
    return series_document(*_stored(svc, series_id))


def list_series(svc: LabService, limit: int = 100) -> list[dict[str, Any]]:
    try:
        st = _read(svc)
    except NotFound:
        return []
    try:
        return [series_document(rec, st.series_runs(rec.id), st.series_run_times(rec.id))
                for rec in st.list_series(limit)]
    finally:
        st.close()


def cancel_series(svc: LabService, series_id: int, who: Principal) -> None:
    svc.require_lease(who)
    doc = get_series(svc, series_id)
    if doc["status"] != "running":
        raise Conflict(f"series {series_id} is {doc['status']}, not running")
    if not svc._call(svc.controller.end_series, "cancelled"):
        raise Conflict(f"series {series_id} is not running")
    svc.audit("cancel_series", who, series_id=series_id)


def resume_series(svc: LabService, series_id: int, who: Principal) -> None:
    svc.require_lease(who)
    get_series(svc, series_id)  # 404 before anything else
    svc.refuse_if_busy()
    svc._call(svc.controller.resume_series, series_id)
    svc.audit("resume_series", who, series_id=series_id)


def series_result(svc: LabService, series_id: int) -> dict[str, Any]:
    """The result document with its offline curves (simulated once per change of the series)."""
    rec, runs, _ = _stored(svc, series_id)
    key = (series_id, rec.updated, len(runs))
    with _results_lock:
        if key in _results:
            _results.move_to_end(key)
            return _results[key]
    plan = SeriesPlan.model_validate(rec.plan)
    curves = curves_of(plan, runs)
    with svc.expensive.admitted("a series result"):
        add_offline(curves, plan)
    doc = result_document(rec, plan, runs, curves)
    with _results_lock:
        _results[key] = doc
        while len(_results) > RESULTS_KEPT:
            _results.popitem(last=False)
    return doc
