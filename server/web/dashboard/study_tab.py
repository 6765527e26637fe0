"""Stiffness sweep study from the UI (thesis Figure 4.8): per-period inlet exergy and valve
action against a constant p_s, with the calculated p_s of (3.13) marked, computed by
ppam_core.studies.sweep on a one-process pool (numba releases nothing: a pool keeps the web
process responsive) with a progress bar. Refused while a run is active: on a small machine it
would compete with the real-time loop for the CPU."""

from __future__ import annotations

import threading
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
import viser.uplot as uplot

from ppam_core.studies.sweep import SweepResult, ps_grid_nm, run_sweep
from server.web.dashboard.context import DashboardContext
from server.web.lab_service import Conflict, Invalid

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
    bad = [v for v in values if not 0.1 <= v <= 4.0]
    if bad:
        raise Invalid([f"Frequencies (Hz) = {bad}: trajectory.frequency_hz allowed range [0.1, 4]"])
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
    def __init__(self, ctx: DashboardContext, tab: Any):
        self.ctx = ctx
        gui = ctx.server.gui
        with tab:
            self.freqs = gui.add_text("Frequencies (Hz)", f"{ctx.service.config.trajectory.frequency_hz:g}",
                                      hint="comma-separated, up to 4, each in [0.1, 4] Hz")
            self.ps_start = gui.add_number("p_s from (Nm)", 6.0, step=1.0)
            self.ps_stop = gui.add_number("p_s to (Nm)", 52.0, step=1.0)
            self.ps_step = gui.add_number("p_s step (Nm)", 2.0, step=0.5)
            self.start = gui.add_button("Run stiffness sweep")
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.text = gui.add_markdown("Exergy and valve action per period against a constant p_s; "
                                         "the calculated p_s (3.13) is marked.")
            self.exergy_plot = None
            self.valve_plot = None
            self._tab = tab
        self.start.on_click(self._start)

    def _grid(self) -> list[float]:
        try:
            grid = ps_grid_nm(float(self.ps_start.value), float(self.ps_stop.value), float(self.ps_step.value))
        except ValueError as exc:
            raise Invalid([f"p_s range: {exc}"]) from None
        if grid[0] < 1.0 or grid[-1] > 60.0:
            raise Invalid([f"p_s range {grid[0]:g}..{grid[-1]:g} Nm: controller.ps_nm allowed range [1, 60]"])
        return grid

    def _start(self, event: Any) -> None:
        def do(who: Any) -> None:
            freqs = parse_frequencies(self.freqs.value)
            grid = self._grid()
            if len(freqs) * len(grid) > MAX_POINTS:
                raise Invalid([f"{len(freqs) * len(grid)} simulations: at most {MAX_POINTS} from the dashboard "
                               "(use `ppam study sweep` for more)"])
            if self.ctx.service.active_run_id() is not None:
                raise Conflict("a run is active: the sweep would compete with the real-time loop; wait for it to end")
            self.ctx.service.require_lease(who)
            self._run(freqs, grid)
            self.ctx.notify(event.client, "Stiffness sweep", "Done.", "green", 4.0)

        threading.Thread(target=self.ctx.act, args=(event, "Stiffness sweep", do, "sweep"), daemon=True).start()

    def _run(self, freqs: list[float], grid: list[float]) -> None:
        total = len(freqs) * len(grid)
        done = 0
        self.progress.value = 0.0
        self.text.content = f"Running {total} simulations..."

        def progress(n: int, _batch: int) -> None:
            nonlocal done
            done += n
            self.progress.value = 100.0 * done / total

        with ProcessPoolExecutor(max_workers=1) as pool:
            result = run_sweep(self.ctx.service.config, freqs, grid, executor=pool, progress=progress)
        self.show(result)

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
            for plot in (self.exergy_plot, self.valve_plot):
                if plot is not None:
                    plot.remove()
            with self._tab:
                self.exergy_plot = gui.add_uplot(ex, series("J/period"), title="Inlet exergy per period", aspect=1.6,
                                                 scales=scales)
                self.valve_plot = gui.add_uplot(va, series("ms/period"), title="Valve action per period", aspect=1.6,
                                                scales=scales)
            lines = ["| f (Hz) | calculated p_s | least exergy at | least valve action at |", "|---:|---:|---:|---:|"]
            lines += [f"| {f.frequency_hz:g} | {f.ps_calculated_nm:.1f} Nm | {f.ps_optimal_exergy_nm:g} Nm | "
                      f"{f.ps_optimal_valve_nm:g} Nm |" for f in result.frequencies]
            self.text.content = "\n".join(lines)
            self.progress.value = 100.0
