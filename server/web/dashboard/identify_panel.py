"""Model tab, "Identify from runs": pick stored runs and menu parameters (each
browser its own picks), Identify runs `ppam identify --run`'s code path (LabService.identify,
off the GUI thread, the replays in a worker process) with a progress bar; then the result table
(value ± stderr, initial, bounds, correlations and the parameters the runs cannot separate) and
the residuals before and after, for every browser; "Use as model" writes the identifiable values
into the configuration (the lease holder only; audited by LabService.use_identified_model, the
same as POST /api/identify/apply)."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import viser.uplot as uplot

from ppam_core.identification.fit import MAX_ITERATIONS, Identification
from ppam_core.identification.menu import MENU
from server.runs.identification_job import MAX_RUNS, RunsIdentification
from server.runs.storage import TERMINAL_STATUSES
from server.web.dashboard.context import DashboardContext, add_plot
from server.web.dashboard.fields import Form, FormView
from server.web.dashboard.plotting_tab import HISTORY_RUNS, run_label
from server.web.lab_service import Conflict, Invalid

NO_RUNS = "(no finished run)"


class IdentificationCancelled(Exception):
    """Raised from the fit's progress callback: the fit stops at its next batch of replays."""
MAX_PLOT_POINTS = 4000  # per residual plot: the records one after another, every k-th sample
CHANNELS = (("angle (deg)", math.degrees(1.0)), ("p1 (bar gauge)", 1.0), ("p2 (bar gauge)", 1.0))


def parse_run_ids(text: str) -> list[int]:
    try:
        ids = [int(x) for x in text.replace(";", ",").replace(" ", ",").split(",") if x.strip()]
    except ValueError:
        raise Invalid([f"Runs to fit = {text!r}: expected run ids separated by commas, e.g. 3, 4"]) from None
    if not 1 <= len(ids) <= MAX_RUNS:
        raise Invalid([f"Runs to fit: give 1 to {MAX_RUNS} run ids (pick one and press Add run)"])
    return ids


def residual_curves(done: RunsIdentification) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per channel (t, nominal - measured, identified - measured), the records one after another."""
    res = done.result
    out = []
    for j, (_, scale) in enumerate(CHANNELS):
        t, before, after = [], [], []
        t0 = 0.0
        for i, rec in enumerate(done.records):
            measured = (rec.theta_rad, rec.p1_bar, rec.p2_bar)[j]
            t.append(rec.t_s - rec.t_s[0] + t0)
            before.append((res.simulated_before[i][:, j] - measured) * scale)
            after.append((res.simulated_after[i][:, j] - measured) * scale)
            t0 = float(t[-1][-1]) + rec.config.controller.sample_time_s
        ts, b, a = np.concatenate(t), np.concatenate(before), np.concatenate(after)
        k = max(1, math.ceil(ts.size / MAX_PLOT_POINTS))
        out.append((ts[::k], b[::k], a[::k]))
    return out


def _num(x: float | None, digits: int = 4) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def unmoved_reasons(res: Identification) -> list[str]:
    """Why a parameter came out at its initial guess (a user reads "identified" as "changed")."""
    out = []
    for p in res.parameters:
        if p.value is None or not math.isclose(p.value, p.initial, rel_tol=1e-6, abs_tol=1e-12):
            continue
        name = p.key.rsplit(".", 1)[-1]
        if not p.identifiable:
            out.append(f"**{name}** stays at its initial value: these runs cannot determine it "
                       f"({p.note or 'not identifiable'}); the other parameters' fit does not need it.")
        else:
            out.append(f"**{name}** stays at its initial value: the residuals hardly change with it in these "
                       "runs, so no step of the fit lowered them by moving it (the initial value fits as well as "
                       "any nearby); runs that excite it more (larger swings, other p_s) can move it.")
    return out


def result_markdown(res: Identification) -> str:
    """Narrow enough for the panel: value ± stderr, initial, bounds; correlations; residual RMS; warnings."""
    lines = ["| parameter | value ± stderr | initial | bounds |", "|---|---|---|---|"]
    for p in res.parameters:
        value = f"{_num(p.value)} ± {_num(p.stderr, 2)}" if p.identifiable else f"{_num(p.value)}, **not identifiable**"
        lines.append(f"| {p.key.rsplit('.', 1)[-1]} | {value} | {_num(p.initial)} | [{p.bounds[0]:g}, {p.bounds[1]:g}] |")
    keys = [p.key.rsplit(".", 1)[-1] for p in res.parameters]
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            c = float(res.correlation[i, j])
            lines.append(f"\ncorrelation {keys[i]} / {keys[j]}: {_num(c) if math.isfinite(c) else 'undetermined'}")
    lines += ["", "| residual RMS | nominal | identified |", "|---|---|---|"]
    lines += [f"| {ch} | {_num(res.rms_before[ch])} | {_num(res.rms_after[ch])} |" for ch in res.rms_before]
    lines += [f"\n**Warning:** {w}" for w in res.warnings]
    lines += [f"\n{why}" for why in unmoved_reasons(res)]
    applied = res.values(identifiable_only=True)
    use = (", ".join(f"`{k}` = {v:.4g}" for k, v in applied.items()) if applied
           else "nothing: no parameter is identifiable from these runs")
    return "\n".join(lines) + f"\n\n**Use as model** writes {use}."


class IdentifyPanel:
    def __init__(self, ctx: DashboardContext, form: Form):
        """Declared inside the Model tab (the caller's open container)."""
        self.ctx, self.form = ctx, form
        self._cancelled = threading.Event()
        self._running = threading.Event()  # an identification runs (its Cancel is enabled)
        self._identified: dict[str, float] = {}  # what Use as model would write (it is enabled while any)
        gui = ctx.server.gui
        self.folder = gui.add_folder("Identify from runs", expand_by_default=False)
        with self.folder:
            gui.add_markdown("Fit model parameters to stored runs: their recorded valve commands replayed "
                             "through the plant against the measured angle and pressures, starting from the "
                             "model configured here (docs/identification.md). Refused during a run.")
            form.local("ident_run", lambda g, o: g.add_dropdown("Stored run", self._options(), order=o))
            form.local("ident_add", lambda g, o: g.add_button("Add run", order=o, hint="add the stored run to the list"))
            form.local("ident_runs", lambda g, o: g.add_text(
                "Runs to fit", "", order=o, hint=f"run ids, comma-separated, 1 to {MAX_RUNS}"))
            with gui.add_folder("Parameters"):
                for key in (k for k in MENU if "[" not in k):
                    self._checkbox(form, key)
                with gui.add_folder("Single valves and muscles", expand_by_default=False):
                    for key in (k for k in MENU if "[" in k):
                        self._checkbox(form, key)
            form.button("identify", "Identify", self._identify, hint="needs control; the rig takes no run meanwhile")
            form.button("identify_cancel", "Cancel identification", self._cancel, available=self._running.is_set,
                        color="gray", hint="stop the fit after the replays in flight; nothing is identified")
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.status = gui.add_markdown("No identification yet.")
            self.table = gui.add_markdown("")
            form.button("identify_use", "Use as model", self._use, available=lambda: bool(self._identified),
                        hint="the identifiable values into the configuration (needs control; audited)")
        self.plots: list[Any] = []
        self._labels: dict[str, int] = {}
        form.on_build.append(self._built)

    @staticmethod
    def _checkbox(form: Form, key: str) -> None:
        """Labelled by the key's last part (unique in the menu), the whole key in the hint."""
        e = MENU[key]
        hint = f"{e.key}: {e.description}; search bounds [{e.bounds[0]:g}, {e.bounds[1]:g}] {e.unit}".rstrip()
        form.local(f"ident:{key}", lambda g, o: g.add_checkbox(key.rsplit(".", 1)[-1], False, order=o, hint=hint))

    # -- the stored runs of each browser's picker ---------------------------------------------------
    def _options(self, runs: list[dict] | None = None) -> tuple[str, ...]:
        """`runs`: the stored runs as the caller just read them, else read here."""
        if runs is None:
            runs = self.ctx.service.list_runs(HISTORY_RUNS)
        fresh = {run_label(r): r["id"] for r in runs if r["status"] in TERMINAL_STATUSES}  # a valve test's run says so
        # kept, not replaced: a label names its run for good, and another browser's picker may
        # still show one that this refill no longer lists
        self._labels.update(fresh)
        return tuple(fresh) or (NO_RUNS,)

    def refresh_runs(self, runs: list[dict] | None = None) -> None:
        options = self._options(runs)
        for view in list(self.ctx.views.values()):
            handle = view.handle("ident_run")
            if tuple(handle.options) != options:
                handle.options = options
                handle.value = options[0]

    def _built(self, view: FormView) -> None:
        view.handle("ident_add").on_click(lambda _e: self._add(view))

    def _add(self, view: FormView) -> None:
        picked = view.value("ident_run")
        run_id = self._labels.get(picked)
        if run_id is None:
            self.ctx.notify(view.client, "Add run", f"{picked!r} is not a finished stored run: pick one in Stored run",
                            color="yellow")
            return
        text = view.value("ident_runs")
        ids = [x.strip() for x in text.split(",") if x.strip()]
        if str(run_id) not in ids:
            view.handle("ident_runs").value = ", ".join([*ids, str(run_id)])

    # -- identify -------------------------------------------------------------------------------------
    def _identify(self, event: Any) -> None:
        def do(who: Any) -> None:
            view = self.ctx.view(event.client)
            if view is None:
                raise Conflict("this browser's form is still loading: try again in a moment")
            runs = parse_run_ids(view.value("ident_runs"))
            params = [k for k in MENU if view.value(f"ident:{k}")]
            if not params:
                raise Invalid(["Parameters: tick at least one"])
            # refused before the shared panel changes: an observer's press changes no one's view
            self.ctx.service.require_lease(who)
            self.ctx.service.refuse_if_busy()
            # The fit stops when it converges, usually long before its iteration limit: a share of
            # that limit would creep and then jump to 100 %. So the bar only says "working" and the
            # line counts what was done.
            replays = iterations = 0
            started = time.monotonic()
            self._cancelled.clear()
            self._running.set()
            with self.ctx.server.atomic():  # the last result goes as this one starts
                self._remove_plots()
                self.table.content = ""
                self._identified = {}
                self.progress.animated = True
                self.progress.value = 100.0
                self.status.content = f"Identifying {', '.join(params)} from runs {', '.join(map(str, runs))}..."
            self.form.refresh_buttons()

            def progress(n: int, _batch: int) -> None:
                nonlocal replays, iterations
                if self._cancelled.is_set():
                    raise IdentificationCancelled
                replays += n
                iterations += n > 1  # a Jacobian: one per iteration of the fit
                self.status.content = (f"Identifying: iteration {iterations} (it stops on convergence, at most "
                                       f"{MAX_ITERATIONS}), {replays} replays, {time.monotonic() - started:.0f} s")

            try:
                done = self.ctx.service.identify(runs, params, {}, who, progress=progress)
            except IdentificationCancelled:
                with self.ctx.server.atomic():
                    self.progress.value = 0.0
                    self.status.content = (f"Identification cancelled after {replays} replays "
                                           f"({time.monotonic() - started:.0f} s): nothing identified.")
                self.ctx.notify(event.client, "Identify", "Cancelled.", "yellow", 4.0)
                return
            finally:
                self._running.clear()
                self.form.refresh_buttons()
                self.progress.animated = False
            self.show(runs, done)
            self.ctx.notify(event.client, "Identify", f"Done in {done.result.wall_s:.1f} s.", "green", 4.0)

        def refused(reason: str) -> None:
            if self.status.content.startswith("Identifying"):  # it had started (else nobody's view changes)
                self.progress.value = 0.0
                self.status.content = f"Not identified: {reason}"

        threading.Thread(target=self.ctx.act, args=(event, "Identify", do, "identify", refused), daemon=True).start()

    def _cancel(self, event: Any) -> None:
        def do(who: Any) -> None:
            self.ctx.service.require_lease(who)
            if not self._running.is_set():
                raise Conflict("no identification is running")
            self._cancelled.set()
            self.ctx.notify(event.client, "Identify", "Cancelling after the replays in flight...", "blue", 3.0)

        self.ctx.act(event, "Cancel identification", do)

    def _remove_plots(self) -> None:
        for plot in self.plots:
            plot.remove()
        self.plots = []

    def show(self, runs: list[int], done: RunsIdentification) -> None:
        gui = self.ctx.server.gui
        res = done.result
        curves = residual_curves(done)
        scales = {"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)}
        with self.ctx.server.atomic():
            self._remove_plots()
            with self.folder:
                self.plots = [add_plot(gui,
                    (t, before, after),
                    (uplot.Series(label="t (s)"), uplot.Series(label="nominal model", stroke="#1f77b4", width=1.0),
                     uplot.Series(label="identified model", stroke="#d62728", width=1.0)),
                    title=f"Residual {label}, simulated - measured", aspect=2.2, scales=scales)
                    for (label, _), (t, before, after) in zip(CHANNELS, curves, strict=True)]
            self.table.content = result_markdown(res)
            self.status.content = (f"Identified from runs {', '.join(map(str, runs))} in {res.wall_s:.1f} s "
                                   f"({res.evaluations} replays).")
            self.progress.value = 100.0
            self._identified = res.values(identifiable_only=True)
        self.form.refresh_buttons()

    # -- use as model -----------------------------------------------------------------------------
    def _use(self, event: Any) -> None:
        def do(who: Any) -> None:
            values = dict(self._identified)
            if not values:
                raise Conflict("no identified values: run Identify first")
            self.ctx.service.use_identified_model(values, who)
            self.ctx.config_changed()
            self.ctx.notify(event.client, "Use as model", "Configuration updated: " + ", ".join(
                f"{k} = {v:.4g}" for k, v in values.items()), "green", 8.0)

        self.ctx.act(event, "Use as model", do)
