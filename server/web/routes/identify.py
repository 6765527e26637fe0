"""POST /api/identify: model parameters from stored runs (`ppam identify --run`'s code path);
POST /api/identify/apply: identified values into the configuration ("Use as model")."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ppam_core.config import ExperimentConfig
from server.runs.identification_job import RunsIdentification
from server.web.deps import CONTROL, AuthFirstRoute, Lab, Operator, error_responses
from server.web.schemas import IdentificationView, IdentifyBody, UseModelBody


def identification_answer(run_ids: list[int], done: RunsIdentification) -> dict[str, Any]:
    """`ppam identify --json`'s document, with the runs and the undetermined parameters named."""
    doc = done.result.as_dict()
    unidentifiable = [p.key for p in done.result.parameters if not p.identifiable]
    return {"runs": run_ids, "unidentifiable": unidentifiable, **doc}


def identify_router() -> APIRouter:
    router = APIRouter(route_class=AuthFirstRoute, tags=["identify"])

    # def endpoints: they run in the threadpool (an identification takes seconds to minutes), the
    # replays themselves in one worker process, so the event loop and the e-stop never wait for them.
    @router.post("/api/identify", response_model=IdentificationView,
                 responses=error_responses(401, 403, 404, 409, 413, 422))
    def identify(svc: Lab, who: Operator, body: IdentifyBody) -> dict:
        """Replay the runs' recorded valve commands through the plant and fit `params` to the measured
        angle and pressures (docs/identification.md), starting from the current configuration's model.
        Per parameter value, stderr, initial and bounds; the correlation matrix; the parameters and
        pairs the records cannot separate; residual RMS per channel before and after; wall time.
        422 names the field: a key unknown or outside the menu, bounds that exclude the nominal value
        or leave the key's range, a run too short or without the needed channels; 404 for a run
        that does not exist; 409 while a run, a test or another identification or sweep is active
        (it would take the real-time loop's CPU) or the lease is someone else's."""
        return identification_answer(body.runs, svc.identify(body.runs, body.params, body.bounds, who))

    @router.post("/api/identify/apply", response_model=ExperimentConfig, responses=CONTROL)
    def use_as_model(svc: Lab, who: Operator, body: UseModelBody) -> dict:
        """Use as model: write identified values (menu keys) into the configuration of the next runs,
        validated by its schema and audited (`use_identified_model`, who and the values); a refused key
        or value changes nothing."""
        return svc.use_identified_model(body.values, who).model_dump(mode="json")

    return router
