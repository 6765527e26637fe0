"""Series on the rig from the dashboard (docs/series.md): a grid over one key (p_s by default)
per frequency, or a tune of it, with a progress bar and ETA, the objective against the key
filling in run by run while the live plots show the current run, Cancel and Resume, and the
result with the offline curves of the model once it has ended. The series runs in the rig
process like `ppam series`; this panel only starts it and reads its stored progress."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import viser.uplot as uplot

from server.series.plan import OBJECTIVE_UNITS, OBJECTIVES, PS_KEY
from server.web import series_service
from server.web.dashboard.context import DashboardContext, add_plot
from server.web.dashboard.fields import Form, range_text
from server.web.dashboard.study_tab import COLOURS, MAX_FREQUENCIES, parse_frequencies
from server.web.lab_service import Conflict, Invalid

TERMINAL = ("done", "stopped", "cancelled", "failed")


def series_plot_data(curves: list[dict], key: str) -> tuple[np.ndarray, ...]:
    """One shared x (every value measured or simulated); each curve has its own points there and
    NaN at the others' (uPlot draws no point at NaN and joins its line across): a rig curve shows
    only the values its runs measured, never values read off a line between them."""
    xs = sorted({r["x"] for c in curves for r in c["rows"] if r["mean"] is not None}
                | {p[0] for c in curves for p in c.get("offline", {}).get(key, [])})
    x = np.array(xs or [0.0])
    index = {v: i for i, v in enumerate(xs)}

    def on_x(points: list[tuple[float, float]]) -> np.ndarray:
        y = np.full(x.shape, np.nan)
        for px, py in points:
            y[index[px]] = py
        return y

    out = [x]
    for c in curves:
        out.append(on_x([(r["x"], r["mean"]) for r in c["rows"] if r["mean"] is not None]))
        pts = c.get("offline", {}).get(key, [])
        if key and pts:
            out.append(on_x([(p[0], p[1]) for p in pts]))
    return tuple(out)


def series_y_range(data: tuple[np.ndarray, ...]) -> tuple[float, float] | None:
    """The objective axis's range over the curves' finite values, padded 5 %: uPlot's own range
    starts from a curve's first value, and a curve whose first value is a NaN gap (a tune's runs
    at other values than the offline sweep's first) would leave the axis without one."""
    ys = np.concatenate([np.asarray(y, dtype=float) for y in data[1:]]) if len(data) > 1 else np.zeros(0)
    ys = ys[np.isfinite(ys)]
    if not ys.size:
        return None
    lo, hi = float(ys.min()), float(ys.max())
    pad = 0.05 * (hi - lo) if hi > lo else max(1.0, 0.05 * abs(hi))
    return lo - pad, hi + pad


class SeriesTab:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx = ctx
        self._tab = tab
        gui = ctx.server.gui
        with tab:
            gui.add_markdown("A **series** of runs on the rig: each value in turn, a rest between runs, every run "
                             "stored. *tune* finds the least objective in a few runs (docs/series.md).")
            form.local("series_kind", lambda g, o: g.add_dropdown(
                "Series kind", ("grid", "tune"), initial_value="grid", order=o,
                hint="grid: every value from..to by step; tune: a search for the least objective over [from, to]"))
            form.local("series_key", lambda g, o: g.add_text(
                "Varied key", PS_KEY, order=o, hint="a numeric configuration key, e.g. controller.ps_nm"))
            ps = range_text(PS_KEY, unit="Nm")
            form.local_number("series_from", "From", 10.0, f"the first value; {PS_KEY}{ps}")
            form.local_number("series_to", "To", 40.0, "the last value (included)")
            form.local_number("series_step", "Step (grid)", 5.0, "a grid's spacing; a tune's resolution is 0.5")
            form.local("series_freqs", lambda g, o: g.add_text(
                "Frequencies (Hz)", f"{ctx.service.config.trajectory.frequency_hz:g}", order=o,
                hint=f"a curve per frequency, up to {MAX_FREQUENCIES}, each trajectory.frequency_hz"
                     + range_text("trajectory.frequency_hz", unit="Hz")))
            form.local("series_objective", lambda g, o: g.add_dropdown(
                "Objective", OBJECTIVES, initial_value="exergy_in_j", order=o,
                hint="per period over the run's energy window, both muscles"))
            form.local_number("series_repeat", "Repeat (grid)", 1.0, "runs per value, 1 to 50")
            form.local_number("series_rest", "Rest at most (s)", 60.0, "valves vented before each run, until still")
            form.local_number("series_settle", "Still within (deg)", 2.0, "the angle's swing over 0.5 s")
            form.button("series_start", "Start series", self._start, hint="needs control; the rig is the series' until it ends")
            form.button("series_cancel", "Cancel series", self._cancel, hint="the current run ends, its data kept")
            form.button("series_resume", "Resume series", self._resume, hint="continue the last stopped series")
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.text = gui.add_markdown("No series yet.")
            self.links = gui.add_markdown("")
        self.plot: Any = None
        self._shown: tuple | None = None
        self._result_for: tuple | None = None
        self._doc: dict | None = None
        self._lock = threading.Lock()

    # -- actions ------------------------------------------------------------------------------------
    def _body(self, event: Any) -> dict:
        view = self.ctx.view(event.client)
        if view is None:
            raise Conflict("this browser's form is still loading: try again in a moment")
        kind, key = view.value("series_kind"), view.value("series_key").strip()
        lo, hi = view.number("series_from"), view.number("series_to")
        freqs = parse_frequencies(view.value("series_freqs"))
        repeat = view.number("series_repeat")
        if repeat != int(repeat):
            raise Invalid([f"Repeat (grid) = {repeat:g}: a whole number of runs"])
        body: dict[str, Any] = {"kind": kind, "objective": view.value("series_objective"),
                                "rest_s": view.number("series_rest"), "settle_deg": view.number("series_settle"),
                                "grid": {"trajectory.frequency_hz": freqs} if key != "trajectory.frequency_hz" else {}}
        if kind == "tune":
            body["tune"] = {key: [lo, hi]}
        else:
            step = view.number("series_step")
            if step <= 0 or hi < lo:
                raise Invalid([f"From {lo:g} To {hi:g} Step {step:g}: needs From <= To and Step > 0"])
            count = int(np.floor((hi - lo) / step + 1e-9)) + 1
            body["grid"][key] = [float(round(lo + i * step, 9)) for i in range(count)]
            body["repeat"] = int(repeat)
        return body

    def _start(self, event: Any) -> None:
        def do(who: Any) -> None:
            series_id = series_service.start_series(self.ctx.service, self._body(event), who)
            self.ctx.notify(event.client, "Series", f"Series {series_id} started.", "green", 4.0)
            self.refresh()

        self.ctx.act(event, "Start series", do, "series")

    def _cancel(self, event: Any) -> None:
        def do(who: Any) -> None:
            doc = self._doc
            if doc is None or doc["status"] != "running":
                raise Conflict("no series is running")
            series_service.cancel_series(self.ctx.service, doc["series_id"], who)
            self.ctx.notify(event.client, "Series", "Cancelling: the current run ends now.", "blue", 4.0)

        self.ctx.act(event, "Cancel series", do)

    def _resume(self, event: Any) -> None:
        def do(who: Any) -> None:
            doc = self._doc
            if doc is None or not doc["resumable"]:
                raise Conflict("no stopped series to resume" if doc is None else
                               f"series {doc['series_id']} is {doc['status']}: only a stopped series resumes")
            series_service.resume_series(self.ctx.service, doc["series_id"], who)
            self.ctx.notify(event.client, "Series", f"Series {doc['series_id']} resumed.", "green", 4.0)

        self.ctx.act(event, "Resume series", do)

    # -- the view -----------------------------------------------------------------------------------
    def refresh(self) -> None:
        """The latest series' progress (STATUS_HZ); its result once when it has ended."""
        with self._lock:
            latest = series_service.list_series(self.ctx.service, 1)
            if not latest:
                return
            doc = self._doc = latest[0]
            shown = (doc["series_id"], doc["status"], len(doc["runs"]))
            if shown == self._shown:
                return
            self._shown = shown
            self._show_progress(doc)
            self._plot(self._live_curves(doc), doc, offline=None)
            if doc["status"] in TERMINAL and self._result_for != shown:
                self._result_for = shown
                threading.Thread(target=self._show_result, args=(doc,), daemon=True, name="ppam-series-result").start()

    def _show_progress(self, doc: dict) -> None:
        p = doc["progress"]
        unit = OBJECTIVE_UNITS[doc["objective"]]
        planned = f"at most {p['planned']}" if p["at_most"] else str(p["planned"])
        line = f"Series **{doc['series_id']}** ({doc['kind']}): **{doc['status']}**, {p['done']} of {planned} runs"
        if doc.get("eta_s") is not None:
            line += f", about {doc['eta_s']:.0f} s to go"
        if doc.get("cause"):
            line += f". Ended by {doc['cause']['reason']}: {doc['cause'].get('detail', '')}"
        if doc["status"] == "stopped":
            line += " — Resume continues it (reset first after a trip)"
        opt = doc.get("optimum")
        if opt:
            values = ", ".join(f"{k} = {v:g}" for k, v in opt["values"].items())
            so_far = "" if doc["status"] in TERMINAL else " so far"
            line += f"\n\nOptimum{so_far}: {values}: {opt['objective']:.3f} {unit} per period"
        self.progress.value = 100.0 * p["done"] / max(1, p["planned"])
        self.text.content = line

    @staticmethod
    def _live_curves(doc: dict) -> list[dict]:
        """Per frequency, the counted runs' objective against the varied key (before the result)."""
        plan = doc["plan"]
        x_key = next(iter(plan["tune"]), None) or (PS_KEY if PS_KEY in plan["grid"] else list(plan["grid"])[-1])
        groups: dict[tuple, dict[float, list[float]]] = {}
        for r in doc["runs"]:
            if r["counted"] and r["objective"] is not None:
                fixed = tuple((k, v) for k, v in r["values"].items() if k != x_key)
                groups.setdefault(fixed, {}).setdefault(r["values"][x_key], []).append(r["objective"])
        return [{"fixed": dict(f), "x_key": x_key,
                 "rows": [{"x": x, "mean": float(np.mean(v))} for x, v in sorted(pts.items())]}
                for f, pts in groups.items()]

    def _plot(self, curves: list[dict], doc: dict, offline: str | None) -> None:
        if not curves:
            return
        unit = OBJECTIVE_UNITS[doc["objective"]]
        x_key = curves[0]["x_key"]
        series = [uplot.Series(label="p_s (Nm)" if x_key == PS_KEY else x_key)]
        for i, c in enumerate(curves):
            name = "".join(f"{v:g} Hz " if k == "trajectory.frequency_hz" else f"{k} {v:g} "
                           for k, v in c["fixed"].items())
            series.append(uplot.Series(label=f"{name}rig ({unit})", stroke=COLOURS[i % len(COLOURS)], width=2.0))
            if offline and c.get("offline", {}).get(offline):
                series.append(uplot.Series(label=f"{name}{offline} model", stroke=COLOURS[i % len(COLOURS)],
                                           width=1.0, dash=(4.0, 4.0)))
        data = series_plot_data(curves, offline or "")
        y_range = series_y_range(data)
        y_scale = uplot.Scale(auto=True) if y_range is None else uplot.Scale(auto=False, range=y_range)
        gui = self.ctx.server.gui
        with self.ctx.server.atomic():
            if self.plot is not None:
                self.plot.remove()
            with self._tab:
                self.plot = add_plot(gui, data, tuple(series), title=f"{doc['objective']} per period, series "
                                          f"{doc['series_id']}", aspect=1.6,
                                          scales={"x": uplot.Scale(time=False, auto=True), "y": y_scale})

    def _show_result(self, doc: dict) -> None:
        try:
            result = series_service.series_result(self.ctx.service, doc["series_id"])
        except Exception as exc:  # noqa: BLE001 - the progress stays; say why the curves are missing
            self.links.content = f"The result could not be computed: {exc}"
            return
        self._plot(result["curves"], doc, offline="nominal")
        best = [r for r in doc["runs"] if r["counted"] and r["objective"] is not None]
        link = ""
        if best:
            run_id = min(best, key=lambda r: r["objective"])["run_id"]
            link = f"[the optimum's run {run_id} in the plot workspace](/workspace?run={run_id}) · "
        sid = doc["series_id"]
        self.links.content = (f"{link}[result.png](/api/series/{sid}/result.png) · "
                              f"[result.csv](/api/series/{sid}/result.csv) · [result.json](/api/series/{sid}/result.json)")
