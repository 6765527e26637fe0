"""The rig's controls: e-stop, reset, gains, valve and leak tests, and the control lease."""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor

from fastapi import APIRouter

from server.control.plans import LeakTestPlan, ValveTestPlan
from server.web.deps import CONTROL, AuthFirstRoute, Lab, Operator, error_responses
from server.web.schemas import (
    Estopped,
    GainsBody,
    GainsResult,
    LeakTestResult,
    LeaseBody,
    LeaseReleased,
    LeaseTaken,
    LeaseView,
    ResetDone,
    ValveTestResult,
)


def control_router() -> APIRouter:
    # Rig calls block (a valve test takes ~1 s): they run in the threadpool (def, not async def).
    router = APIRouter(route_class=AuthFirstRoute, tags=["control"])
    # the e-stop's own threads: a worker pool busy with downloads and reports must not delay a stop
    estop_threads = ThreadPoolExecutor(max_workers=2, thread_name_prefix="ppam-estop")

    @router.post("/api/estop", response_model=Estopped, responses=error_responses(401, 403, 413, 422, 503))
    async def estop(svc: Lab, who: Operator) -> dict:
        """Latch the safe state now (inlets closed, exhausts open, supply off). Needs no lease."""
        await asyncio.get_running_loop().run_in_executor(estop_threads, svc.estop, who)
        return {"state": "tripped"}

    @router.post("/api/reset", response_model=ResetDone, responses=CONTROL)
    def reset(svc: Lab, who: Operator) -> dict:
        """Unlatch the e-stop/interlock; 409 while its cause persists."""
        svc.reset(who)
        return {"state": "idle"}

    @router.post("/api/gains", response_model=GainsResult, responses=CONTROL)
    def set_gains(svc: Lab, who: Operator, body: GainsBody) -> dict:
        """PID gains, applied to a running controller at once and kept for the next runs."""
        return svc.set_gains(body.kp, body.kd, body.ki, who)

    @router.post("/api/valve-test", response_model=ValveTestResult, responses=CONTROL)
    def valve_test(svc: Lab, who: Operator, body: ValveTestPlan) -> dict:
        """Pulse one valve signal of one muscle; the pressure slope against the ISO 6358 model, with verdict."""
        return svc.valve_test(body, who)

    @router.post("/api/leak-test", response_model=LeakTestResult, responses=CONTROL)
    def leak_test(svc: Lab, who: Operator, body: LeakTestPlan) -> dict:
        """Fill both muscles, close every valve, and judge `muscle`'s pressure slope (of P (V/V0)^n, bar/s,
        ~0 when tight; both muscles when none is named) against the tolerance. 409 while a run or test
        is active or the e-stop is latched."""
        return svc.leak_test(body, who)

    @router.get("/api/lease", response_model=LeaseView)
    def get_lease(svc: Lab) -> dict:
        st = svc.lease.state()
        return {"holder": st.holder, "remaining_s": st.remaining_s}

    @router.post("/api/lease", response_model=LeaseTaken, responses=error_responses(401, 403, 409, 413, 422))
    def take_lease(svc: Lab, who: Operator, body: LeaseBody | None = None) -> dict:
        """Take the control lease (renew it if yours); `force` takes it over from its holder (audited)."""
        svc.take_lease(who, force=bool(body and body.force))
        return {"holder": who.name}

    @router.delete("/api/lease", response_model=LeaseReleased, responses=error_responses(401, 403, 413))
    def release_lease(svc: Lab, who: Operator) -> dict:
        return {"released": svc.release_lease(who)}

    return router
