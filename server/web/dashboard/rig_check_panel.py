"""The "Rig check" folder of the Valve Test tab: the bring-up check of a new rig (the same steps
as `ppam rig-check`, server/control/rig_check_plan.py), walked one confirmed step at a time by
the operator holding the control lease. Every step runs in the rig process (the
interlock gates every valve); the finished pass/fail table is stored as a `rig_check` event.
"""

from __future__ import annotations

import threading
from typing import Any

from server.control.rig_check_plan import Step, steps
from server.web.dashboard.context import DashboardContext
from server.web.dashboard.fields import Form


def table_markdown(checks: list[dict]) -> str:
    if not checks:
        return ""
    rows = [f"| {'PASS' if c['pass'] else '**FAIL**'} | {c['name']} | {c['detail']} |" for c in checks]
    return "\n".join(["| | check | detail |", "|---|---|---|", *rows])


class RigCheckPanel:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx, self.form = ctx, form
        self._awaiting = threading.Event()  # a step waits for Confirm or Skip
        gui = ctx.server.gui
        with tab, gui.add_folder("Rig check", expand_by_default=False):
            gui.add_markdown("The first thing to run on a new rig: every channel at rest, a hand-moved swing for "
                             "the encoder, then each valve signal pulsed once you confirm it.")
            form.button("rig_check", "Start rig check", self._start, hint="needs the control lease; refused during a run")
            self.prompt = gui.add_markdown("")
            form.button("rig_check_confirm", "Confirm and run this step", self._confirm, available=self._awaiting.is_set)
            form.button("rig_check_skip", "Skip this step", self._skip, available=self._awaiting.is_set)
            self.verdict = gui.add_markdown("")
            self.table = gui.add_markdown("")
        self.plan: list[Step] = steps()
        self.next = len(self.plan)  # nothing in progress
        self.checks: list[dict] = []

    # -- the walk ---------------------------------------------------------------------------------
    def _start(self, event: Any) -> None:
        def do(who: Any) -> None:
            self.ctx.service.require_lease(who)  # before the shared panel changes: an observer's press changes nothing
            self.ctx.service.refuse_if_busy()
            self.checks, self.next = [], 0
            self.verdict.content = ""
            self._run(who)  # the channel readings need no confirmation

        self.ctx.act(event, "Rig check", do, once="rig-check")

    def _confirm(self, event: Any) -> None:
        self.ctx.act(event, "Rig check", self._run, once="rig-check")

    def _skip(self, event: Any) -> None:
        def do(who: Any) -> None:
            step = self.plan[self.next]
            self.checks.append({"name": step.signal or "encoder swing", "pass": False, "detail": "skipped by the operator"})
            self.next += 1
            self._advance(who)

        self.ctx.act(event, "Rig check", do, once="rig-check")

    def _run(self, who: Any) -> None:
        if self.next >= len(self.plan):
            return
        step = self.plan[self.next]
        self.prompt.content = f"Running: {step.prompt}"
        self._await_step(False)
        try:
            self.checks += self.ctx.service.rig_check(step.kind, step.signal, who)
        except Exception:  # refused or failed (the notification says why): offer the same step again
            self._advance(who)
            raise
        self.next += 1
        self._advance(who)

    def _advance(self, who: Any) -> None:
        """Show the table so far and the next step's prompt, or finish and store the table."""
        self.table.content = table_markdown(self.checks)
        if self.next < len(self.plan):
            step = self.plan[self.next]
            self.prompt.content = f"**Next ({self.next + 1}/{len(self.plan)}):** {step.prompt}"
            self._await_step(True)
            return
        self.prompt.content = ""
        self._await_step(False)
        doc = self.ctx.service.record_rig_check(self.checks, who)
        self.show(doc)

    def _await_step(self, awaiting: bool) -> None:
        """Confirm and Skip enabled (for the lease holder) while a step waits for the operator."""
        if awaiting:
            self._awaiting.set()
        else:
            self._awaiting.clear()
        self.form.refresh_buttons()

    def show(self, doc: dict) -> None:
        failed = sum(not c["pass"] for c in doc["checks"])
        self.verdict.content = ("**PASS**: every check passed." if doc["pass"] else
                                f"**FAIL**: {failed} of {len(doc['checks'])} checks failed (details below).")
        self.table.content = table_markdown(doc["checks"])
