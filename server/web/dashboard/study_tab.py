"""Stiffness sweep study from the UI (thesis Figure 4.8): per-period inlet exergy and valve
action against a constant p_s, with the calculated p_s of (3.13) marked, computed by
ppam_core.studies.sweep on the web process's one-worker study pool (server/web/study_pool.py;
numba releases nothing: a worker keeps the web process responsive) with a progress bar. Refused
while a run is active: on a small machine it would compete with the real-time loop for the CPU;
while it runs, Start (and the valve and leak tests) are refused naming the sweep, and any lease
holder can cancel it."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import viser.uplot as uplot

from ppam_core.studies.grids import DEFAULT_PS_RANGE_NM
from ppam_core.studies.sweep import SweepResult, ps_grid_nm, run_sweep
from server.web.dashboard.context import DashboardContext, add_plot
from server.web.dashboard.fields import Form, FormView, field_info, range_text
from server.web.lab_service import Conflict, Invalid

SWEEP = "stiffness sweep"


class SweepCancelled(Exception):
    pass

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")
MAX_FREQUENCIES = 4
MAX_POINTS = 200


def parse_frequencies(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.replace(";", ",").split(",") if x.strip()]
    except ValueError:
        raise Invalid([f"Frequencies (Hz) = {text!r}: expected comma-separated numbers, e.g. 1.5, 2"]) from None
    if not 1 <= len(values) <= MAX_FREQUENCIES:
        raise Invalid([f"Frequencies (Hz): give 1 to {MAX_FREQUENCIES} values"])
    _, lo, hi = field_info("trajectory.frequency_hz")
    bad = [v for v in values if not lo <= v <= hi]
    if bad:
        raise Invalid([f"Frequencies (Hz) = {bad}: trajectory.frequency_hz allowed range [{lo:g}, {hi:g}]"])
    return values


def curves(result: SweepResult, quantity: str) -> tuple[tuple[np.ndarray, ...], list[float]]:
    """uPlot data: x = the p_s grid plus each calculated p_s; one curve per frequency,
    and one marker per frequency that follows its curve except for a vertical line from 0 to
    the top of the plot at the calculated p_s (uPlot's auto-range breaks on NaN gaps)."""
    grid = np.array([r.ps_nm for r in result.frequencies[0].rows])
    marks = [f.ps_calculated_nm for f in result.frequencies]
    # each calculated p_s four times: along the curve, down to 0, up to the top, back to the curve
    x = np.sort(np.concatenate([grid, *([marks] * 4)]))
    top = max(getattr(r, quantity) for f in result.frequencies for r in f.rows)
    curves_y = [np.interp(x, grid, [getattr(r, quantity) for r in f.rows]) for f in result.frequencies]
    markers = []
    for f, y in zip(result.frequencies, curves_y, strict=True):
        m = y.copy()
        idx = np.flatnonzero(np.isclose(x, f.ps_calculated_nm))
        if idx.size >= 4:
            m[idx[1]], m[idx[2]] = 0.0, top
        markers.append(m)
    return (x, *curves_y, *markers), marks


class StudyTab:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx, self.form = ctx, form
        self._sweeping = threading.Event()  # a sweep of this dashboard runs (its Cancel is enabled)
        gui = ctx.server.gui
        ps_range = "controller.ps_nm" + range_text("controller.ps_nm", unit="Nm")
        with tab:
            form.local("freqs", lambda g, o: g.add_text(
                "Frequencies (Hz)", f"{ctx.service.config.trajectory.frequency_hz:g}", order=o,
                hint=f"comma-separated, up to {MAX_FREQUENCIES}, each trajectory.frequency_hz"
                     + range_text("trajectory.frequency_hz", unit="Hz")))
            start, stop, step = DEFAULT_PS_RANGE_NM  # the grid of `ppam study sweep`
            form.local_number("ps_start", "p_s from (Nm)", start, ps_range)
            form.local_number("ps_stop", "p_s to (Nm)", stop, ps_range)
            form.local_number("ps_step", "p_s step (Nm)", step, "the grid's spacing (Nm)")
            form.button("sweep", "Run stiffness sweep", self._start, hint="needs control; refused during a run")
            form.button("sweep_cancel", "Cancel sweep", self._cancel, available=self._sweeping.is_set, color="gray",
                        hint="stop the running sweep after the simulations in progress")
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.text = gui.add_markdown("Exergy and valve action per period against a constant p_s; "
                                         "the calculated p_s (3.13) is marked.")
            self.exergy_plot = None
            self.valve_plot = None
            self._tab = tab
        self._cancelled = threading.Event()

    @staticmethod
    def _grid(view: FormView) -> list[float]:
        try:
            grid = ps_grid_nm(view.number("ps_start"), view.number("ps_stop"), view.number("ps_step"))
        except ValueError as exc:
            raise Invalid([f"p_s range: {exc}"]) from None
        _, lo, hi = field_info("controller.ps_nm")
        if grid[0] < lo or grid[-1] > hi:
            raise Invalid([f"p_s range {grid[0]:g}..{grid[-1]:g} Nm: controller.ps_nm allowed range [{lo:g}, {hi:g}]"])
        return grid

    def _start(self, event: Any) -> None:
        def do(who: Any) -> None:
            view = self.ctx.view(event.client)
            if view is None:
                raise Conflict("this browser's form is still loading: try again in a moment")
            freqs = parse_frequencies(view.value("freqs"))
            grid = self._grid(view)
            if len(freqs) * len(grid) > MAX_POINTS:
                raise Invalid([f"{len(freqs) * len(grid)} simulations: at most {MAX_POINTS} from the dashboard "
                               "(use `ppam study sweep` for more)"])
            self.ctx.service.require_lease(who)
            self.ctx.service.begin_activity(SWEEP, who, cancel_hint=" or cancel it (Study tab)")
            try:
                result = self._run(freqs, grid)
            finally:
                self.ctx.service.end_activity()
                self._sweeping.clear()
                self.form.refresh_buttons()
            if result is None:
                self.ctx.notify(event.client, "Stiffness sweep", "Cancelled.", "yellow", 4.0)
            else:
                self.show(result)
                self.ctx.notify(event.client, "Stiffness sweep", "Done.", "green", 4.0)

        threading.Thread(target=self.ctx.act, args=(event, "Stiffness sweep", do, "sweep"), daemon=True).start()

    def _cancel(self, event: Any) -> None:
        def do(who: Any) -> None:
            self.ctx.service.require_lease(who)
            if self.ctx.service.activity is None:
                raise Conflict("no sweep is running")
            self._cancelled.set()
            self.ctx.service.audit("sweep_cancel", who)
            self.ctx.notify(event.client, "Stiffness sweep", "Cancelling...", "blue", 3.0)

        self.ctx.act(event, "Cancel sweep", do)

    def _run(self, freqs: list[float], grid: list[float]) -> SweepResult | None:
        """The sweep, or None when cancelled (the simulations in flight finish in the background)."""
        total = len(freqs) * len(grid)
        done = 0
        self._cancelled.clear()
        with self.ctx.server.atomic():  # the last sweep's curves go as this one starts
            self._remove_plots()
            self.progress.value = 0.0
            self.text.content = f"Running {total} simulations..."
        self._sweeping.set()
        self.form.refresh_buttons()

        def progress(n: int, _batch: int) -> None:
            nonlocal done
            if self._cancelled.is_set():
                raise SweepCancelled
            done += n
            self.progress.value = 100.0 * done / total

        try:
            # one simulation per task: a Cancel stops the sweep within one simulation, and only
            # that one runs on in the background
            return run_sweep(self.ctx.service.config, freqs, grid, executor=self.ctx.service.study_pool.executor(),
                             progress=progress, chunk_size=1)
        except SweepCancelled:
            self.text.content = f"Sweep cancelled after {done} of {total} simulations."
            return None

    def _remove_plots(self) -> None:
        for plot in (self.exergy_plot, self.valve_plot):
            if plot is not None:
                plot.remove()
        self.exergy_plot = self.valve_plot = None

    def show(self, result: SweepResult) -> None:
        gui = self.ctx.server.gui
        labels = [f"{f.frequency_hz:g} Hz" for f in result.frequencies]

        def series(unit: str) -> tuple:
            out = [uplot.Series(label="p_s (Nm)")]
            out += [uplot.Series(label=f"{lab} ({unit})", stroke=COLOURS[i], width=1.5)
                    for i, lab in enumerate(labels)]
            out += [uplot.Series(label=f"calculated p_s {lab}", stroke=COLOURS[i], width=1.0, dash=(4.0, 4.0))
                    for i, lab in enumerate(labels)]
            return tuple(out)

        ex, _ = curves(result, "exergy_in_j")
        va, _ = curves(result, "valve_total_ms")
        scales = {"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)}
        with self.ctx.server.atomic():
            self._remove_plots()
            with self._tab:
                self.exergy_plot = add_plot(gui, ex, series("J/period"), title="Inlet exergy per period", aspect=1.6,
                                                 scales=scales)
                self.valve_plot = add_plot(gui, va, series("ms/period"), title="Valve action per period", aspect=1.6,
                                                scales=scales)
            lines = ["| f (Hz) | calculated p_s | least exergy at | least valve action at |", "|---:|---:|---:|---:|"]
            lines += [f"| {f.frequency_hz:g} | {f.ps_calculated_nm:.1f} Nm | {f.ps_optimal_exergy_nm:g} Nm | "
                      f"{f.ps_optimal_valve_nm:g} Nm |" for f in result.frequencies]
            self.text.content = "\n".join(lines)
            self.progress.value = 100.0
