"""Model tab (thesis Figure 2.22): the discs on the pendulum (check boxes with their masses)
and other masses give m1; link parameters; a measured free-oscillation period with the inertia
it implies beside the model's D (SPEC §4); atmospheric and supply pressure, polytropic exponent,
dead volume."""

from __future__ import annotations

from typing import Any

from ppam_core.pendulum import inertia_from_free_period_kgm2, mounted_mass_kg, pendulum_model
from server.web.dashboard.context import DashboardContext
from server.web.dashboard.fields import Form


class ModelTab:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx, self.form = ctx, form
        gui = ctx.server.gui
        pend = ctx.service.config.model.pendulum
        with tab:
            with gui.add_folder("Discs on the pendulum"):
                self.discs = [
                    gui.add_checkbox(f"{d.name} ({d.mass_kg:.3f} kg)", d.mounted, hint="mounted on the pendulum")
                    for d in pend.discs
                ]
                self.other = gui.add_number("Other masses (kg)", float(pend.other_masses_kg), step=0.01,
                                            hint="model.pendulum.other_masses_kg [0, 10] kg, at l1")
                self.m1_text = gui.add_markdown("")
            with gui.add_folder("Link"):
                form.number(gui, "m1 distance l1 (m)", "model.pendulum.l1_m", unit="m", step=0.005)
                form.number(gui, "Link mass m2 (kg)", "model.pendulum.m2_kg", unit="kg", step=0.01)
                form.number(gui, "Link length l2 (m)", "model.pendulum.l2_m", unit="m", step=0.005)
                form.number(gui, "Link inertia I2 (kg m^2)", "model.pendulum.i2_kgm2", unit="kg m^2", step=0.001)
                form.number(gui, "Link CoG alpha", "model.pendulum.alpha", step=0.01)
            with gui.add_folder("Free oscillation"):
                self.period = gui.add_number("Free-oscillation period (s)", 1.28, step=0.01,
                                             hint="measured with deflated muscles; implies D = M_g (T / 2 pi)^2")
                self.inertia_text = gui.add_markdown("")
            with gui.add_folder("Pneumatics"):
                form.number(gui, "Atmospheric pressure (bar abs)", "model.pneumatics.atm_bar_abs", unit="bar", step=0.01)
                form.number(gui, "Supply pressure (bar abs)", "model.pneumatics.supply_bar_abs", unit="bar", step=0.1)
                form.number(gui, "Polytropic exponent n", "model.pneumatics.polytropic_n", step=0.05)
                form.number(gui, "Dead volume (ml)", "model.pneumatics.dead_volume_ml", unit="ml", step=1.0)
        form.providers.append(self.mass_partial)
        for box in self.discs:
            box.on_update(self._mass_changed)
        self.other.on_update(self._mass_changed)
        self.period.on_update(lambda _e: self.refresh())
        ctx.config_listeners.append(self.refresh)
        ctx.config_listeners.append(self._mirror)
        self.refresh()

    def mass_partial(self) -> dict[str, Any]:
        """Discs and other masses, and m1 = their sum (the model uses m1)."""
        pend = self.ctx.service.config.model.pendulum
        discs = [d.model_copy(update={"mounted": bool(box.value)}) for d, box in zip(pend.discs, self.discs, strict=True)]
        trial = pend.model_copy(update={"discs": discs, "other_masses_kg": float(self.other.value)})
        return {"model": {"pendulum": {
            "discs": [d.model_dump() for d in discs], "other_masses_kg": float(self.other.value),
            "m1_kg": round(mounted_mass_kg(trial), 6),
        }}}

    def _mass_changed(self, event: Any) -> None:
        if event.client is None:
            return
        self.form.apply_partial(event, "Pendulum masses", self.mass_partial())

    def _mirror(self) -> None:
        pend = self.ctx.service.config.model.pendulum
        for d, box in zip(pend.discs, self.discs, strict=False):
            if box.value != d.mounted:
                box.value = d.mounted
        if self.other.value != pend.other_masses_kg:
            self.other.value = pend.other_masses_kg

    def refresh(self) -> None:
        pend = self.ctx.service.config.model.pendulum
        model = pendulum_model(pend)
        discs_kg = mounted_mass_kg(pend) - pend.other_masses_kg
        self.m1_text.content = (f"m1 = **{pend.m1_kg:.3f} kg** (mounted discs {discs_kg:.3f} kg"
                                f" + other {pend.other_masses_kg:.3f} kg)")
        period = float(self.period.value)
        if period > 0:
            d_est = inertia_from_free_period_kgm2(period, model.gravity_moment_nm)
            self.inertia_text.content = (
                f"Implied inertia D_est = **{d_est:.4f} kg m^2** beside the model's D = **{model.inertia_kgm2:.4f} kg m^2** "
                f"({(d_est / model.inertia_kgm2 - 1) * 100:+.1f} %); M_g = {model.gravity_moment_nm:.2f} N m"
            )
        else:
            self.inertia_text.content = "Free-oscillation period must be positive (s)."
