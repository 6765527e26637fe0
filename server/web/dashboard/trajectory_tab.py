"""Trajectory tab (§2.4): kind, amplitude, offset, frequency and end frequency, duration; the
smooth start (initial angle, approach, hold); free oscillation (every valve closed from
`trajectory.release_s`); and a preview of the desired trajectory (ppam_core.trajectory.desired)
before starting."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import viser.uplot as uplot

from ppam_core.config import ExperimentConfig
from ppam_core.params import trajectory_params
from ppam_core.trajectory import desired
from server.web.dashboard.context import DashboardContext, add_plot
from server.web.dashboard.fields import Form, FormView

PREVIEW_POINTS = 600


def preview_series(cfg: ExperimentConfig, points: int = PREVIEW_POINTS) -> tuple[np.ndarray, np.ndarray]:
    tp = trajectory_params(cfg)
    t = np.linspace(0.0, cfg.run.duration_s, points)
    theta = np.array([math.degrees(desired(tp, float(x))[0]) for x in t])
    return t, theta


def release_partial(view: FormView) -> dict:
    """trajectory.release_s: the release time while Free oscillation is ticked, else None."""
    on = bool(view.value("release_on"))
    return {"trajectory": {"release_s": view.number("trajectory.release_s") if on else None}}


class TrajectoryTab:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx, self.form = ctx, form
        gui = ctx.server.gui
        with tab:
            form.dropdown(gui, "Trajectory kind", "trajectory.kind")
            form.number(gui, "Amplitude (deg)", "trajectory.amplitude_deg", unit="deg")
            form.number(gui, "Offset (deg)", "trajectory.offset_deg", unit="deg")
            form.number(gui, "Frequency (Hz)", "trajectory.frequency_hz", unit="Hz")
            form.number(gui, "End frequency (Hz)", "trajectory.frequency_end_hz", unit="Hz")
            form.number(gui, "Chirp sweep time (s)", "trajectory.sweep_s", unit="s")
            form.number(gui, "Duration (s)", "run.duration_s", unit="s")
            with gui.add_folder("Smooth start", expand_by_default=False):
                form.number(gui, "Initial angle (deg)", "trajectory.initial_angle_deg", unit="deg")
                form.number(gui, "Approach time (s)", "trajectory.approach_s", unit="s")
                form.number(gui, "Hold at the start (s)", "trajectory.hold_s", unit="s")
                form.number(gui, "Approach p_s (Nm)", "trajectory.approach_ps_nm", unit="Nm")
            with gui.add_folder("Free oscillation"):
                form.checkbox(gui, "Free oscillation (release)", "trajectory.release_s", name="release_on",
                              hint="close every valve at the release time and let the pendulum swing "
                                   "(trajectory.release_s; off = driven for the whole run)",
                              shown=lambda cfg: cfg.trajectory.release_s is not None, partial=release_partial)
                form.number(gui, "Release time (s)", "trajectory.release_s", unit="s",
                            shown=lambda cfg: cfg.trajectory.release_s if cfg.trajectory.release_s is not None
                            else round(cfg.run.duration_s / 2, 3),
                            partial=release_partial)
            self.plot = add_plot(gui,
                (np.zeros(0), np.zeros(0)),  # drawn once a browser shows it (ctx.defer)
                (uplot.Series(label="time (s)"), uplot.Series(label="desired angle (deg)", stroke="#1f77b4", width=1.5)),
                title="Desired trajectory (preview)", aspect=1.6,
                scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
            )
        ctx.defer(self._show_preview)

    def _show_preview(self) -> None:
        t, th = preview_series(self.ctx.service.config)
        with self.ctx.server.atomic():
            self.plot.data = (t, th)
