"""The service's own state: health and the rig-level event log."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from server.web.deps import AuthFirstRoute, Lab, error_responses
from server.web.schemas import Event, Health


def service_router() -> APIRouter:
    router = APIRouter(route_class=AuthFirstRoute, tags=["service"])

    @router.get("/api/health", response_model=Health)
    async def health(svc: Lab) -> dict:
        """Backend, web and controller pids, the controller's state and loop health, telemetry rate,
        and `estop_url`. Answered from the rig's state as last heard (`controller.health_age_s`), on
        the event loop: no round trip to the rig process, no worker thread. An answer older than a
        missed refresh (after a freeze) is brought up to date first, within 1 s."""
        await svc.health_cache.until_current()
        return svc.health()

    @router.get("/api/events", response_model=list[Event], responses=error_responses(422))
    def rig_events(svc: Lab,
                   limit: Annotated[int, Query(ge=1, le=1000, description="the newest this many")] = 100,
                   ) -> list[dict]:
        """Rig-level events (no run active): the audit of operator actions between runs, e.g. config
        changes, lease take-overs, resets, valve tests. A run's own events are in GET /api/runs/{id}."""
        return svc.rig_events(limit)

    return router
