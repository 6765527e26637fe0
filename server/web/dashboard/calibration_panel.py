"""Pressure-sensor calibration (§2.3.2) in the Valve Test tab: the stored fit (the data
directory's calibration.json: per channel V = offset + sensitivity * p, residuals) and a button
that runs `ppam calibrate`'s procedure through the rig process. On the simulated rig its
reference regulator sets each known pressure; on the NI card the operator sets it on the
reference gauge and confirms each step."""

from __future__ import annotations

import threading
from typing import Any

from hardware.calibration import DEFAULT_PRESSURES_BAR_ABS
from server.web.auth import Principal
from server.web.dashboard.context import DashboardContext
from server.web.dashboard.fields import Form
from server.web.lab_service import Conflict, Invalid

DEFAULT_PRESSURES = ", ".join(f"{p:g}" for p in DEFAULT_PRESSURES_BAR_ABS)
CONFIRM_TIMEOUT_S = 600.0


def parse_pressures(text: str) -> list[float]:
    try:
        return [float(x) for x in text.replace(";", ",").split(",") if x.strip()]
    except ValueError:
        raise Invalid([f"Known pressures (bar abs) = {text!r}: expected comma-separated numbers, e.g. 1.5, 2.5"]) from None


def calibration_markdown(doc: dict | None, source: str | None) -> str:
    if doc is None:
        return f"No calibration stored: using {source or 'the channel map nominal'}."
    if "error" in doc:
        return f"Stored calibration unreadable: {doc['error']}"
    lines = [f"Stored fit ({doc.get('created', '?')}, {doc.get('backend', '?')} rig), V = offset + sensitivity × p:", "",
             "| channel | offset (V) | sensitivity (V per bar abs) | max residual (mbar) |", "|---|---:|---:|---:|"]
    for name, ch in sorted(doc.get("channels", {}).items()):
        cal = ch.get("calibration", {})
        lines.append(f"| {name} | {cal.get('offset_v', float('nan')):.4f} | {cal.get('sensitivity_v_per_bar', float('nan')):.4f} "
                     f"| {ch.get('max_abs_residual_bar', float('nan')) * 1e3:.1f} |")
    pressures = next(iter(doc.get("channels", {}).values()), {}).get("pressures_bar_abs")
    if pressures:
        lines += ["", "Known pressures: " + ", ".join(f"{p:g}" for p in pressures) + " bar abs"]
    return "\n".join(lines)


class CalibrationPanel:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx = ctx
        gui = ctx.server.gui
        with tab, gui.add_folder("Pressure sensor calibration"):
            self.stored = gui.add_markdown(calibration_markdown(ctx.service.stored_calibration(), None))
            form.local("cal_pressures", lambda g, o: g.add_text(
                "Known pressures (bar abs)", DEFAULT_PRESSURES, order=o,
                hint="at least 2 distinct, each in [1, 4] bar abs; both muscles are held at each"))
            form.button("calibrate", "Run calibration", self._run,
                        hint="ppam calibrate's procedure: refused during a run or test")

    def refresh(self, source: str | None = None) -> None:
        self.stored.content = calibration_markdown(self.ctx.service.stored_calibration(), source)

    def _confirm(self, client: Any, p_bar_abs: float) -> bool:
        """The real rig: the operator sets the reference gauge, then Continue (or Cancel)."""
        answer: list[bool] = []
        done = threading.Event()
        with client.gui.add_modal("Calibration step") as modal:
            client.gui.add_markdown(f"Set **both muscles to {p_bar_abs:g} bar abs** on the reference gauge, then Continue.")
            go = client.gui.add_button("Continue", color="green")
            stop = client.gui.add_button("Cancel calibration")

        def reply(ok: bool) -> None:
            answer.append(ok)
            modal.close()
            done.set()

        go.on_click(lambda _e: reply(True))
        stop.on_click(lambda _e: reply(False))
        return done.wait(CONFIRM_TIMEOUT_S) and answer[0]

    def _run(self, event: Any) -> None:
        def do(who: Principal) -> None:
            view = self.ctx.view(event.client)
            if view is None:
                raise Conflict("this browser's form is still loading: try again in a moment")
            pressures = parse_pressures(view.value("cal_pressures"))
            prompt = None if self.ctx.service.backend == "sim" else (lambda p: self._confirm(event.client, p))
            self.ctx.service.require_lease(who)  # before the shared panel changes: an observer's press changes nothing
            self.ctx.service.refuse_if_busy()
            self.stored.content = f"Calibrating at {', '.join(f'{p:g}' for p in pressures)} bar abs..."
            try:
                result = self.ctx.service.calibrate(pressures, who, before_point=prompt)
            finally:
                self.refresh()
            worst = max(ch["max_abs_residual_bar"] for ch in result["channels"].values())
            self.ctx.notify(event.client, "Calibration", f"Stored and in use; max residual {worst * 1e3:.1f} mbar.",
                            "green", 6.0)

        threading.Thread(target=self.ctx.act, args=(event, "Calibration", do, "valve-test"), daemon=True).start()
