"""Model tab (thesis Figure 2.22): the discs on the pendulum (check boxes with their masses)
and other masses give m1; link parameters; a measured free-oscillation period with the inertia
it implies beside the model's D (SPEC §4); atmospheric and supply pressure, polytropic exponent,
dead volume; the controller-model errors of §3.4.1 (`deviation.*`, shown in %); and "Identify
from runs" (identify_panel.py): the model fitted to stored runs, and "Use as model"."""

from __future__ import annotations

from typing import Any

from ppam_core.pendulum import inertia_from_free_period_kgm2, mounted_mass_kg, pendulum_model
from server.web.dashboard.context import DashboardContext
from server.web.dashboard.fields import Form, FormView
from server.web.dashboard.identify_panel import IdentifyPanel
from server.web.lab_service import Invalid

DEVIATIONS = (("Inertia D error (%)", "deviation.inertia"), ("Centre-of-gravity error (%)", "deviation.cog"),
              ("Mass error (%)", "deviation.mass"), ("Muscle force error (%)", "deviation.force"),
              ("Online p_s error (%)", "deviation.ps"))


def _mounted(cfg: Any, i: int) -> bool:
    discs = cfg.model.pendulum.discs  # the REST API may have changed the list since the start
    return i < len(discs) and discs[i].mounted


class ModelTab:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx, self.form = ctx, form
        gui = ctx.server.gui
        pend = ctx.service.config.model.pendulum
        with tab:
            with gui.add_folder("Discs on the pendulum"):
                for i, d in enumerate(pend.discs):
                    form.checkbox(gui, f"{d.name} ({d.mass_kg:.3f} kg)", "model.pendulum.discs", name=f"disc{i}",
                                  hint="mounted on the pendulum", shown=lambda cfg, i=i: _mounted(cfg, i),
                                  partial=self.mass_partial)
                form.number(gui, "Other masses (kg)", "model.pendulum.other_masses_kg", unit="kg",
                            partial=self.mass_partial)
                self.m1_text = gui.add_markdown("")
            with gui.add_folder("Link"):
                form.number(gui, "m1 distance l1 (m)", "model.pendulum.l1_m", unit="m")
                form.number(gui, "Link mass m2 (kg)", "model.pendulum.m2_kg", unit="kg")
                form.number(gui, "Link length l2 (m)", "model.pendulum.l2_m", unit="m")
                form.number(gui, "Link inertia I2 (kg m^2)", "model.pendulum.i2_kgm2", unit="kg m^2")
                form.number(gui, "Link CoG alpha", "model.pendulum.alpha")
            with gui.add_folder("Free oscillation"):
                # a calculator of this browser's own, not a configuration key
                form.local_number("period", "Free-oscillation period (s)", 1.28,
                                  hint="measured with deflated muscles; implies D = M_g (T / 2 pi)^2", leased=False)
                form.local("inertia_text", lambda g, order: g.add_markdown("", order=order), leased=False)
            with gui.add_folder("Pneumatics"):
                form.number(gui, "Atmospheric pressure (bar abs)", "model.pneumatics.atm_bar_abs", unit="bar abs")
                form.number(gui, "Supply pressure (bar abs)", "model.pneumatics.supply_bar_abs", unit="bar abs")
                form.number(gui, "Polytropic exponent n", "model.pneumatics.polytropic_n")
                form.number(gui, "Dead volume (ml)", "model.pneumatics.dead_volume_ml", unit="ml")
            with gui.add_folder("Controller-model errors", expand_by_default=False):
                gui.add_markdown("Fractional errors of the controller's model against the plant (§3.4.1); "
                                 "the simulated rig keeps the true values.")
                for label, key in DEVIATIONS:
                    form.number(gui, label, key, scale=100.0, unit="%")
            self.identify = IdentifyPanel(ctx, form)
        form.on_build.append(self._built)
        ctx.config_listeners.append(self.refresh)
        self.refresh()

    def mass_partial(self, view: FormView) -> dict[str, Any]:
        """Discs and other masses, and m1 = their sum (the model uses m1)."""
        pend = self.ctx.service.config.model.pendulum
        discs = [d.model_copy(update={"mounted": bool(view.value(f"disc{i}")) if f"disc{i}" in view.fields
                                      else d.mounted}) for i, d in enumerate(pend.discs)]
        other = view.number("model.pendulum.other_masses_kg")
        trial = pend.model_copy(update={"discs": discs, "other_masses_kg": other})
        return {"model": {"pendulum": {
            "discs": [d.model_dump() for d in discs], "other_masses_kg": other,
            "m1_kg": round(mounted_mass_kg(trial), 6),
        }}}

    def _built(self, view: FormView) -> None:
        view.handle("period").on_update(lambda _e: self._inertia(view))
        self._inertia(view)

    def _inertia(self, view: FormView) -> None:
        model = pendulum_model(self.ctx.service.config.model.pendulum)
        try:
            period = view.number("period")
        except Invalid:
            period = None  # the field says why under it
        if period is None:
            text = "Type the free-oscillation period (s) to see the inertia it implies."
        elif period > 0:
            d_est = inertia_from_free_period_kgm2(period, model.gravity_moment_nm)
            text = (f"Implied inertia D_est = **{d_est:.4f} kg m^2** beside the model's D = "
                    f"**{model.inertia_kgm2:.4f} kg m^2** ({(d_est / model.inertia_kgm2 - 1) * 100:+.1f} %); "
                    f"M_g = {model.gravity_moment_nm:.2f} N m")
        else:
            text = "Free-oscillation period must be positive (s)."
        view.handle("inertia_text").content = text

    def refresh(self) -> None:
        pend = self.ctx.service.config.model.pendulum
        discs_kg = mounted_mass_kg(pend) - pend.other_masses_kg
        self.m1_text.content = (f"m1 = **{pend.m1_kg:.3f} kg** (mounted discs {discs_kg:.3f} kg"
                                f" + other {pend.other_masses_kg:.3f} kg)")
        for view in list(self.ctx.views.values()):
            self._inertia(view)
