"""Valve Test tab (thesis Figure 2.23): pick a muscle and one of its valve signals, a pulse
pattern, start; the pressure response and the verdict against the ISO 6358 model's slope
(server/control/valve_test.py, run by the controller process)."""

from __future__ import annotations

from typing import Any

import numpy as np
import viser.uplot as uplot
from pydantic import ValidationError

from ppam_core.signals import SIGNAL_KINDS
from server.control.plans import ValveTestPlan
from server.web.dashboard.context import DashboardContext
from server.web.dashboard.rig_check_panel import RigCheckPanel
from server.web.lab_service import Invalid


def verdict_markdown(r: dict) -> str:
    word = "PASS" if r["pass"] else "FAIL"
    ratio = r.get("ratio")
    lines = [
        f"**{word}**: muscle {r['muscle']} {r['signal']}",
        f"Measured pressure slope {r['pressure_slope_bar_s']:.2f} bar/s, expected (ISO 6358 model) "
        f"{r['expected_slope_bar_s']:.2f} bar/s" + (f", ratio {ratio:.2f} (tolerance ±{r['tolerance'] * 100:.0f} %)"
                                                   if ratio is not None and np.isfinite(ratio) else ""),
    ]
    if r.get("stopped_at_limit"):
        lines.append("Stopped at the 4 bar abs limit.")
    return "\n\n".join(lines)


def _plan_number(gui: Any, label: str, key: str, scale: float, step: float) -> Any:
    """A number input whose default, range and hint are the valve-test plan's (scaled for display)."""
    info = ValveTestPlan.model_fields[key]
    lo = next(m.ge for m in info.metadata if hasattr(m, "ge")) * scale
    hi = next(m.le for m in info.metadata if hasattr(m, "le")) * scale
    return gui.add_number(label, info.default * scale, min=lo, max=hi, step=step,
                          hint=f"{info.description}, {lo:g}-{hi:g}")


class ValveTestTab:
    def __init__(self, ctx: DashboardContext, tab: Any):
        self.ctx = ctx
        gui = ctx.server.gui
        with tab:
            self.muscle = gui.add_dropdown("Muscle", ("1", "2"), initial_value="1")
            self.signal = gui.add_dropdown("Valve signal", SIGNAL_KINDS, initial_value="inlet_a")
            self.pulses = _plan_number(gui, "Pulses", "pulses", 1.0, step=1)
            self.pulse_ms = _plan_number(gui, "Pulse length (ms)", "pulse_s", 1e3, step=1.0)
            self.gap_ms = _plan_number(gui, "Gap (ms)", "gap_s", 1e3, step=5.0)
            self.start = gui.add_button("Start valve test", hint="refused while a run is active or the e-stop is latched")
            self.verdict = gui.add_markdown("No test yet.")
            self.plot = gui.add_uplot(
                (np.zeros(2),) * 3,
                (uplot.Series(label="t (s)"), uplot.Series(label="pressure (bar abs)", stroke="#d62728", width=1.5),
                 uplot.Series(label="valve command", stroke="#2ca02c", width=1.0, scale="v")),
                title="Pressure response", aspect=2.0,
                scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True),
                        "v": uplot.Scale(auto=False, range=(0.0, 4.0))},
                axes=(uplot.Axis(), uplot.Axis(scale="y"), uplot.Axis(scale="v", side=1, grid={"show": False})),
            )
        self.start.on_click(self._start)
        self.rig_check = RigCheckPanel(ctx, tab)

    def request(self) -> ValveTestPlan:
        try:
            return ValveTestPlan(muscle=int(self.muscle.value), signal=self.signal.value, pulses=int(self.pulses.value),
                                 pulse_s=float(self.pulse_ms.value) / 1e3, gap_s=float(self.gap_ms.value) / 1e3)
        except ValidationError as exc:
            names = {"pulses": "Pulses", "pulse_s": "Pulse length", "gap_s": "Gap"}
            raise Invalid([f"{names.get(str(e['loc'][0]), e['loc'][0])} ({e['loc'][0]} = {e.get('input')!r}): {e['msg']}"
                           for e in exc.errors()]) from None

    def _start(self, event: Any) -> None:
        def do(who: Any) -> None:
            req = self.request()
            self.verdict.content = f"Testing muscle {req.muscle} {req.signal}..."
            result = self.ctx.service.valve_test(req, who)
            self.show(result)
            self.ctx.notify(event.client, "Valve test", "PASS" if result["pass"] else "FAIL",
                            "green" if result["pass"] else "red", 6.0)

        self.ctx.act(event, "Valve test", do, once="valve-test")

    def show(self, r: dict) -> None:
        s = r.get("samples") or {}
        t = np.asarray(s.get("t_s", []), dtype=float)
        p = np.asarray(s.get("p_bar_abs", []), dtype=float)
        sig = np.asarray(s.get("signal", []), dtype=float)
        with self.ctx.server.atomic():
            if t.size >= 2:
                self.plot.data = (t, p, sig)
            self.verdict.content = verdict_markdown(r)
