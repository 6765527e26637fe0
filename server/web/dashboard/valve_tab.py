"""Valve Test tab (thesis Figure 2.23): pick a muscle and one of its valve signals, a pulse
pattern, start; the pressure response and the verdict against the ISO 6358 model's slope
(server/control/valve_test.py, run by the rig process), then the valve's conductance
fitted from the test's stored record against the nominal, with its verdict. The leak test fills both
muscles, closes every valve and judges the picked muscle's pressure slope. The inputs are each
browser's own; their defaults and ranges are the procedures' plans (server/control/plans.py,
also the HTTP bodies and the CLI's)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import viser.uplot as uplot
from pydantic import BaseModel, ValidationError

from ppam_core.params import plant_params
from ppam_core.signals import SIGNAL_KINDS
from ppam_core.valve_model import muscle_volume_m3
from server.control.plans import LeakTestPlan, ValveTestPlan
from server.web.dashboard.context import DashboardContext, add_plot
from server.web.dashboard.fields import Form, FormView
from server.web.dashboard.rig_check_panel import RigCheckPanel
from server.web.lab_service import Conflict, Invalid


def plan_number(form: Form, name: str, plan: type[BaseModel], label: str, key: str, scale: float = 1.0,
                unit: str = "") -> None:
    """A number field whose default, range and hint are the plan's (scaled for display). No bound
    on the field: the plan's validation names the field and its range instead."""
    info = plan.model_fields[key]
    lo = next(m.ge for m in info.metadata if hasattr(m, "ge")) * scale
    hi = next(m.le for m in info.metadata if hasattr(m, "le")) * scale
    hint = f"{info.description}: {key} [{lo:g}, {hi:g}]{(' ' + unit) if unit else ''}"
    form.local_number(name, label, info.default * scale, hint)


def verdict_markdown(r: dict) -> str:
    word = "PASS" if r["pass"] else "FAIL"
    ratio = r.get("ratio")
    lines = [
        f"**{word}**: muscle {r['muscle']} {r['signal']}",
        f"Measured pressure slope {r['pressure_slope_bar_s']:.2f} bar/s, expected (ISO 6358 model) "
        f"{r['expected_slope_bar_s']:.2f} bar/s" + (f", ratio {ratio:.2f} (tolerance ±{r['tolerance'] * 100:.0f} %)"
                                                   if ratio is not None and np.isfinite(ratio) else ""),
    ]
    if r.get("conductance"):
        lines.append(conductance_markdown(r["conductance"], r.get("run_id")))
    if r.get("stopped_at_limit"):
        lines.append("Stopped at the 4 bar abs limit.")
    return "\n\n".join(lines)


def conductance_markdown(c: dict, run_id: int | None) -> str:
    """The valve's conductance fitted from the test's stored run, beside the nominal."""
    if c.get("c_std_l_min_bar") is None:
        return f"Conductance not fitted: {c.get('note') or c['verdict']}"

    def pm(err: float | None, digits: int) -> str:
        return f" ± {err:.{digits}f}" if err is not None else " (± undetermined)"

    return "\n".join([
        f"**Conductance {c['verdict']}** (tolerance ±{c['tolerance'] * 100:g} % of the nominal; fitted from the "
        f"test's record, run {run_id})", "",
        "| C per valve | Std.l/min/bar |", "|---|---:|",
        f"| fitted from the pulse | {c['c_std_l_min_bar']:.2f}{pm(c.get('stderr_std_l_min_bar'), 2)} |",
        f"| nominal: valve_c × {c['key'].rsplit('.', 1)[-1]} | {c['nominal_c_std_l_min_bar']:.2f} |",
        f"| ratio | {c['ratio']:.3f}{pm(c.get('ratio_stderr'), 3)} |",
    ])


STANDARD_BAR_ABS = 1.01325  # a standard litre: at 1.01325 bar and 20 °C (ISO 6358)


def leak_flow_std_l_min(decay_bar_s: float, volume_m3: float) -> float:
    """The air a closed muscle loses, in standard litres per minute, from its pressure decay at
    the volume it was closed with (the hold's temperature taken as the standard's)."""
    return decay_bar_s * volume_m3 / STANDARD_BAR_ABS * 1e3 * 60.0


def leak_markdown(r: dict, volume_m3: float) -> str:
    """The verdict, the leak in physical units, and what was judged: not the pressure itself,
    which also falls as the air heated by the fill cools back to the wall's temperature."""
    m = r["muscle"]
    one = r[f"muscle{m}"]
    slope = r["pressure_slope_bar_s"]
    change = one["end_bar_abs"] - one["start_bar_abs"]
    lines = [
        f"**Leak test {'PASS' if r['pass'] else 'FAIL'}**: muscle {m}, leak "
        f"**{max(0.0, leak_flow_std_l_min(-slope, volume_m3)):.3f} Std.l/min** at {one['start_bar_abs']:.2f} bar abs "
        f"(slope of P (V/V0)^n {slope * 1e3:+.2f} mbar/s, allowed down to {-r['tolerance_bar_s'] * 1e3:g} mbar/s; "
        f"the muscle's volume at the hanging angle {volume_m3 * 1e6:.0f} ml)",
        f"Closed at {one['start_bar_abs']:.2f} bar abs for {r['hold_s']:g} s, ended at {one['end_bar_abs']:.2f} bar abs "
        f"({change * 1e3:+.0f} mbar). What is judged is P (V/V0)^n, which stays constant in a tight closed muscle "
        "however the pendulum moves: the pressure itself changes with the muscle's volume as the pendulum settles "
        "between the two closed muscles. It also falls while the air the fill compressed and heated cools back to "
        "the muscle's wall: that fall is the temperature settling, not a leak, and a leak would show as a steady "
        "fall of P (V/V0)^n.",
    ]
    if one["start_bar_abs"] > r["fill_bar_abs"] + 0.05:
        lines.append(f"The fill ended at {one['start_bar_abs']:.2f} bar abs, above the {r['fill_bar_abs']:g} asked: "
                     "the inlet closes once the measured pressure reaches the target, and the pressure read then "
                     "is that of air still hot from its compression (it falls as it cools, above).")
    return "\n\n".join(lines)


def _problems(exc: ValidationError, names: dict[str, str]) -> list[str]:
    return [f"{names.get(str(e['loc'][0]), e['loc'][0])} ({e['loc'][0]} = {e.get('input')!r}): {e['msg']}"
            for e in exc.errors()]


class ValveTestTab:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx = ctx
        gui = ctx.server.gui
        with tab:
            form.local("muscle", lambda g, o: g.add_dropdown("Muscle", ("1", "2"), initial_value="1", order=o))
            with gui.add_folder("Valve test"):
                form.local("signal", lambda g, o: g.add_dropdown("Valve signal", SIGNAL_KINDS, initial_value="inlet_a",
                                                                 order=o))
                plan_number(form, "pulses", ValveTestPlan, "Pulses", "pulses")
                plan_number(form, "pulse_ms", ValveTestPlan, "Pulse length (ms)", "pulse_s", 1e3, "ms")
                plan_number(form, "gap_ms", ValveTestPlan, "Gap (ms)", "gap_s", 1e3, "ms")
                form.button("valve_test", "Start valve test", self._start,
                            hint="refused while a run is active or the e-stop is latched")
            with gui.add_folder("Leak test"):
                plan_number(form, "fill_bar_abs", LeakTestPlan, "Fill pressure (bar abs)", "fill_bar_abs", unit="bar abs")
                plan_number(form, "hold_s", LeakTestPlan, "Hold closed (s)", "hold_s", unit="s")
                form.button("leak_test", "Leak test", self._leak, hint="fill both muscles, close every valve, judge the "
                            "picked muscle's pressure slope; refused while a run is active")
            self.verdict = gui.add_markdown("No test yet.")
            self.plot = add_plot(gui,
                (np.zeros(2),) * 3,
                (uplot.Series(label="t (s)"), uplot.Series(label="pressure (bar abs)", stroke="#d62728", width=1.5),
                 uplot.Series(label="valve command", stroke="#2ca02c", width=1.0, scale="v")),
                title="Pressure response", aspect=2.0,
                scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True),
                        "v": uplot.Scale(auto=False, range=(0.0, 4.0))},
                axes=(uplot.Axis(), uplot.Axis(scale="y", label="bar abs"),
                      uplot.Axis(scale="v", side=1, grid={"show": False})),
            )
        self.rig_check = RigCheckPanel(ctx, form, tab)

    @staticmethod
    def request(view: FormView) -> ValveTestPlan:
        pulses = view.number("pulses")
        if not pulses.is_integer():
            raise Invalid([f"Pulses: a whole number, not {pulses:g}"])
        try:
            return ValveTestPlan(muscle=int(view.value("muscle")), signal=view.value("signal"),
                                 pulses=int(pulses), pulse_s=view.number("pulse_ms") / 1e3,
                                 gap_s=view.number("gap_ms") / 1e3)
        except ValidationError as exc:
            raise Invalid(_problems(exc, {"pulses": "Pulses", "pulse_s": "Pulse length", "gap_s": "Gap"})) from None

    @staticmethod
    def leak_request(view: FormView) -> LeakTestPlan:
        try:
            return LeakTestPlan(muscle=int(view.value("muscle")), fill_bar_abs=view.number("fill_bar_abs"),
                                hold_s=view.number("hold_s"))
        except ValidationError as exc:
            raise Invalid(_problems(exc, {"fill_bar_abs": "Fill pressure", "hold_s": "Hold closed"})) from None

    def _view(self, event: Any) -> FormView:
        view = self.ctx.view(event.client)
        if view is None:
            raise Conflict("this browser's form is still loading: try again in a moment")
        return view

    def _start(self, event: Any) -> None:
        self._procedure(event, "Valve test", self.request, lambda req: f"Testing muscle {req.muscle} {req.signal}...",
                        self.ctx.service.valve_test, self.show)

    def _leak(self, event: Any) -> None:
        self._procedure(event, "Leak test", self.leak_request,
                        lambda req: f"Leak test: muscle {req.muscle}, both filled to {req.fill_bar_abs:g} bar abs...",
                        self.ctx.service.leak_test, self.show_leak)

    def _procedure(self, event: Any, title: str, request: Callable[[FormView], Any], running: Callable[[Any], str],
                   call: Callable[[Any, Any], dict], show: Callable[[dict], None]) -> None:
        """One procedure from this browser's form: its plan, the verdict line meanwhile, the result
        and a PASS/FAIL notification (one procedure at a time, from any browser)."""
        def do(who: Any) -> None:
            req = request(self._view(event))
            # refused before the shared verdict changes: an observer's press changes no one's view
            self.ctx.service.require_lease(who)
            self.ctx.service.refuse_if_busy()
            with self.ctx.server.atomic():  # the last result goes as the new test starts
                self.verdict.content = running(req)
                self.plot.data = (np.zeros(0),) * 3
            result = call(req, who)
            show(result)
            self.ctx.notify(event.client, title, "PASS" if result["pass"] else "FAIL",
                            "green" if result["pass"] else "red", 6.0)

        self.ctx.act(event, title, do, once="valve-test")

    def show(self, r: dict) -> None:
        s = r.get("samples") or {}
        t = np.asarray(s.get("t_s", []), dtype=float)
        p = np.asarray(s.get("p_bar_abs", []), dtype=float)
        sig = np.asarray(s.get("signal", []), dtype=float)
        with self.ctx.server.atomic():
            if t.size >= 2:
                self.plot.data = (t, p, sig)
            self.verdict.content = verdict_markdown(r)

    def show_leak(self, r: dict) -> None:
        s = r.get("samples") or {}
        t = np.asarray(s.get("t_s", []), dtype=float)
        p = np.asarray(s.get(f"p{r['muscle']}_bar_abs", []), dtype=float)
        with self.ctx.server.atomic():
            if t.size >= 2:
                self.plot.data = (t, p, np.zeros_like(t))
            joint = plant_params(self.ctx.service.config).joint
            self.verdict.content = leak_markdown(r, muscle_volume_m3(0.0, joint, int(r["muscle"]))[0])
