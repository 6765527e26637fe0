"""Control tab (thesis Figure 2.21): start/stop, sample and acquisition time, PID gains (live
during a run), p_s mode and value with the calculated p_s (3.13) shown, bang-bang levels and
the velocity filter. The e-stop and reset live above the tabs (server/web/dashboard/safety_bar.py).
The inputs are each browser's own (server/web/dashboard/fields.py)."""

from __future__ import annotations

from typing import Any

from ppam_core.params import calculated_ps_for
from server.web.auth import Principal
from server.web.dashboard.context import DashboardContext
from server.web.dashboard.fields import Form, FormView
from server.web.lab_service import Conflict

GAINS = ("controller.kp", "controller.kd", "controller.ki")


class ControlTab:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx, self.form = ctx, form
        gui = ctx.server.gui
        with tab:
            with gui.add_folder("Run"):
                form.button("start", "Start", self._start, color="green", hint="validate every field, then start a run")
                form.button("stop", "Stop", self._stop, hint="end the active run now (valves closed)")
                self.run_status = gui.add_markdown("No run yet.")
                form.number(gui, "Sample time (ms)", "controller.sample_time_s", scale=1e3, unit="ms")
                form.number(gui, "Acquisition time (s)", "run.duration_s", unit="s")
                form.number(gui, "Energy from (s)", "energy.start_s", unit="s")
            with gui.add_folder("PID gains (live)"):
                for label, key in (("kp (1/s^2)", "controller.kp"), ("kd (1/s)", "controller.kd"),
                                   ("ki (1/s^3)", "controller.ki")):
                    form.number(gui, label, key, apply=self._apply_gains)
            with gui.add_folder("Stiffness parameter p_s"):
                form.dropdown(gui, "p_s mode", "controller.ps_mode")
                form.number(gui, "p_s (Nm)", "controller.ps_nm", unit="Nm")
                self.calculated = gui.add_markdown("")
                form.number(gui, "Online p_s min (Nm)", "controller.ps_min_nm", unit="Nm")
                form.number(gui, "Online p_s max (Nm)", "controller.ps_max_nm", unit="Nm")
            with gui.add_folder("Bang-bang levels (mbar of pressure error)", expand_by_default=False):
                form.dropdown(gui, "Level table", "controller.bangbang.table")
                for letter in "abcdef":
                    form.number(gui, f"Level {letter} (mbar)", f"controller.bangbang.{letter}_mbar", unit="mbar")
            with gui.add_folder("Velocity filter", expand_by_default=False):
                form.checkbox(gui, "Ideal sensors (true velocity)", "sensors.ideal")
                form.number(gui, "Velocity cut-off (Hz)", "controller.velocity_cutoff_hz", unit="Hz")
        ctx.defer(self._show_calculated)

    # -- actions ---------------------------------------------------------------------------------
    def _start(self, event: Any) -> None:
        def do(who: Principal) -> None:
            view = self.ctx.view(event.client)
            if view is None:
                raise Conflict("this browser's form is still loading: try again in a moment")
            self.ctx.service.refuse_if_busy()  # before the form is applied: a refused Start changes nothing
            self.form.apply_all(view, who)
            run_id = self.ctx.service.start_run({}, who)
            self.run_status.content = f"Run **{run_id}** started."
            self.ctx.notify(event.client, "Run started", f"Run {run_id} is running.", "green", 4.0)

        self.ctx.act(event, "Start", do, once="start")

    def _stop(self, event: Any) -> None:
        def do(who: Principal) -> None:
            run_id = self.ctx.service.active_run_id()
            if run_id is None:
                self.ctx.notify(event.client, "Stop", "No run is active.", "yellow", 4.0)
                return
            self.ctx.service.stop_run(run_id, who)
            self.ctx.notify(event.client, "Stop", f"Run {run_id} is stopping.", "blue", 4.0)

        self.ctx.act(event, "Stop", do)

    def _apply_gains(self, view: FormView, who: Principal) -> None:
        kp, kd, ki = (view.number(k) for k in GAINS)
        out = self.ctx.service.set_gains(kp, kd, ki, who)
        if out.get("applied_to_run"):
            self.ctx.notify(view.client, "PID gains", "Applied to the running controller.", "green", 3.0)

    # -- views -------------------------------------------------------------------------------------
    def _show_calculated(self) -> None:
        cfg = self.ctx.service.config
        try:
            ps = calculated_ps_for(cfg)
            text = f"Calculated p_s (3.13) for this trajectory: **{ps:.2f} Nm**"
        except Exception as exc:  # noqa: BLE001 - show why rather than nothing
            text = f"Calculated p_s unavailable: {exc}"
        if cfg.controller.ps_mode == "calculated":
            text += " (used by the next run)"
        self.calculated.content = text
