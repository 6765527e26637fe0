"""Always visible above the tabs: emergency stop, reset, and the rig's state in one line."""

from __future__ import annotations

from typing import Any

from server.web.dashboard.context import DashboardContext


class SafetyBar:
    def __init__(self, ctx: DashboardContext):
        self.ctx = ctx
        gui = ctx.server.gui
        self.estop = gui.add_button("EMERGENCY STOP", color="red", hint="latch the safe state now: inlets closed, "
                                    "exhausts open, supply off (any logged-in browser may press it)")
        self.reset = gui.add_button("Reset", color="gray", hint="unlatch the e-stop/interlock once its cause is gone")
        self.status = gui.add_markdown("Connecting to the controller...")
        self.estop.on_click(self._estop)
        self.reset.on_click(self._reset)
        self._last = ""

    def _estop(self, event: Any) -> None:
        def do(who: Any) -> None:
            self.ctx.service.estop(who)
            self.ctx.notify(event.client, "Emergency stop", "Safe state latched. Press Reset to continue.", "red", 8.0)

        self.ctx.act(event, "Emergency stop", do)

    def _reset(self, event: Any) -> None:
        def do(who: Any) -> None:
            self.ctx.service.reset(who)
            self.ctx.notify(event.client, "Reset", "Interlock reset: the rig is idle.", "green", 4.0)

        self.ctx.act(event, "Reset", do)

    def refresh(self, health: dict) -> None:
        ctl = health.get("controller", {})
        state = ctl.get("state", "unreachable")
        parts = [f"**State:** {state}"]
        if ctl.get("run_id") is not None:
            parts.append(f"run {ctl['run_id']}")
        trip = ctl.get("trip")
        if state == "tripped" and trip:
            parts.append(f"trip: {trip.get('reason')}")
        parts.append(f"backend {health.get('backend')}")
        lease = health.get("lease", {})
        if lease.get("holder"):
            parts.append(f"operator {lease['holder']}")
        text = " · ".join(parts)
        if text != self._last:
            self._last = text
            self.status.content = text
