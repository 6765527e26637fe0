"""Trajectory tab (§2.4): kind, initial angle, amplitude, offset, frequency and end frequency,
duration, and a preview of the desired trajectory (ppam_core.trajectory.desired) before starting."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import viser.uplot as uplot

from ppam_core.config import ExperimentConfig
from ppam_core.params import trajectory_params
from ppam_core.trajectory import desired
from server.web.dashboard.context import DashboardContext
from server.web.dashboard.fields import Form

PREVIEW_POINTS = 600


def preview_series(cfg: ExperimentConfig, points: int = PREVIEW_POINTS) -> tuple[np.ndarray, np.ndarray]:
    tp = trajectory_params(cfg)
    t = np.linspace(0.0, cfg.run.duration_s, points)
    theta = np.array([math.degrees(desired(tp, float(x))[0]) for x in t])
    return t, theta


class TrajectoryTab:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx, self.form = ctx, form
        gui = ctx.server.gui
        with tab:
            form.dropdown(gui, "Trajectory kind", "trajectory.kind", ("sine", "chirp"), on_applied=self.refresh)
            form.number(gui, "Initial angle (deg)", "trajectory.initial_angle_deg", unit="deg", on_applied=self.refresh)
            form.number(gui, "Approach time (s)", "trajectory.approach_s", unit="s", on_applied=self.refresh)
            form.number(gui, "Amplitude (deg)", "trajectory.amplitude_deg", unit="deg", step=0.5, on_applied=self.refresh)
            form.number(gui, "Offset (deg)", "trajectory.offset_deg", unit="deg", step=0.5, on_applied=self.refresh)
            form.number(gui, "Frequency (Hz)", "trajectory.frequency_hz", unit="Hz", step=0.05, on_applied=self.refresh)
            form.number(gui, "End frequency (Hz)", "trajectory.frequency_end_hz", unit="Hz", step=0.05,
                        on_applied=self.refresh)
            form.number(gui, "Chirp sweep time (s)", "trajectory.sweep_s", unit="s", on_applied=self.refresh)
            form.number(gui, "Duration (s)", "run.duration_s", unit="s", step=0.5, on_applied=self.refresh)
            t, th = preview_series(ctx.service.config)
            self.plot = gui.add_uplot(
                (t, th),
                (uplot.Series(label="time (s)"), uplot.Series(label="desired angle (deg)", stroke="#1f77b4", width=1.5)),
                title="Desired trajectory (preview)", aspect=1.6,
                scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
            )
        ctx.config_listeners.append(self.refresh)

    def refresh(self) -> None:
        t, th = preview_series(self.ctx.service.config)
        with self.ctx.server.atomic():
            self.plot.data = (t, th)
