"""Plotting tab: a link to the plot workspace (/workspace: big plots, zoom, review, overlays),
live uPlot plots of the current run (angle, each muscle's pressure with valve actions, torque,
p_s), the run history with downloads (CSV, MAT, MCAP, PDF and JSON report) and the energy table
of the picked run.

The live plots are the same for every browser (`server.gui`). The run picker, its review link
and its energy table are each browser's own (`Form.local`): one browser picking a run to review
must not change what another one reviews or downloads."""

from __future__ import annotations

from typing import Any

import numpy as np
import viser.uplot as uplot

from server.runs.storage import TERMINAL_STATUSES
from server.runs.tables import energy_rows, loop_line, tracking_line
from server.web.dashboard.context import DashboardContext, add_plot
from server.web.dashboard.fields import Form, FormView
from server.web.telemetry_hub import WINDOW_CHANNELS, WINDOW_S

C = {name: i for i, name in enumerate(WINDOW_CHANNELS)}
WORKSPACE_LINK = ("**[Open the plot workspace](/workspace)**: large plots of your channels, zoom and pan, "
                  "a shared time cursor, pause and scroll back, run review, overlays and comparison "
                  "with the simulation.")
EMPTY = np.zeros(2)
NO_RUN = "(none)"
HISTORY_RUNS = 50  # the newest stored runs a picker offers


def _series(label: str, stroke: str, scale: str = "y", dash: list[float] | None = None) -> uplot.Series:
    s = uplot.Series(label=label, stroke=stroke, width=1.5, scale=scale)
    if dash:
        s["dash"] = tuple(dash)
    return s


def _axes(right_label: str | None = None) -> tuple:
    axes: list[uplot.Axis] = [uplot.Axis(), uplot.Axis(scale="y")]
    if right_label:
        axes.append(uplot.Axis(scale="v", side=1, label=right_label, grid={"show": False}))
    return tuple(axes)


def _program_kind(run: dict) -> str | None:
    """The procedure that stored the run (valve_test, leak_test, rig_check, calibration:
    server/control/rig_service.py), None for an experiment."""
    return (run.get("summary") or {}).get("kind")


def _program_words(kind: str, detail: dict) -> str:
    """What the procedure did, in a few words: its muscle and signal, step, or pressure."""
    muscle = detail.get("muscle")
    parts = [kind.replace("_", " ")]
    if kind == "leak_test":
        parts.append(f"m{muscle}" if muscle else "both muscles")
    elif muscle is not None:
        parts.append(f"m{muscle}")
    for key in ("step", "signal"):
        if detail.get(key):
            parts.append(str(detail[key]))
    if detail.get("reference_bar_abs") is not None:
        parts.append(f"{detail['reference_bar_abs']:g} bar abs")
    return " ".join(parts)


def run_label(run: dict) -> str:
    """The run's id, what made it (an experiment, a series' run, or a procedure in a few words),
    its status and start: every picker says what each stored run is."""
    kind = _program_kind(run)
    series = (run.get("summary") or {}).get("series")
    if kind:
        what = _program_words(kind, run["summary"].get(kind) or {})
    elif series:
        what = f"series {series['id']} run {series['index'] + 1}"
    else:
        what = "experiment"
    return f"run {run['id']} · {what} · {run['status']} · {run['created'][:19]}"


def energy_markdown(run: dict | None) -> str:
    if not run:
        return "No finished run yet."
    summary = run.get("summary")
    rows = energy_rows(summary)
    if not rows:
        return f"Run {run['id']} ({run['status']}): no energy summary."
    lines = [f"**Run {run['id']}** ({run['status']}), per period ({summary['energy']['periods']:.2f} periods)", "",
             "| | Muscle 1 | Muscle 2 | Total |", "|---|---:|---:|---:|"]
    lines += [f"| {label} | {m1:.2f} | {m2:.2f} | {tot:.2f} |" for label, m1, m2, tot in rows]
    lines += ["", tracking_line(summary)]
    if run.get("loop"):
        lines += ["", loop_line(run["loop"])]
    return "\n".join(lines)


class PlottingTab:
    def __init__(self, ctx: DashboardContext, form: Form, tab: Any):
        self.ctx = ctx
        gui = ctx.server.gui
        # wide and low: the panel takes half a wide screen, and the live plots should
        # stand in it two at a time rather than one per screen height
        opts = {"aspect": 2.8,
                "scales": {"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True),
                           "v": uplot.Scale(auto=False, range=(-4.5, 2.5))}}
        with tab:
            gui.add_markdown(WORKSPACE_LINK)
            with gui.add_folder(f"Live (last {WINDOW_S:g} s)"):
                self.live_text = gui.add_markdown("Waiting for a run.")
                self.angle = add_plot(gui,
                    (EMPTY,) * 3, (uplot.Series(label="t (s)"), _series("desired (deg)", "#1f77b4", dash=[6, 4]),
                                   _series("actual (deg)", "#d62728")),
                    title="Angle", axes=_axes(), **opts)
                self.muscles = []
                for m in (1, 2):
                    self.muscles.append(add_plot(gui,
                        (EMPTY,) * 5,
                        (uplot.Series(label="t (s)"), _series("desired (bar gauge)", "#1f77b4", dash=[6, 4]),
                         _series("measured (bar gauge)", "#d62728"), _series("inlets open", "#2ca02c", "v"),
                         _series("exhausts open (neg.)", "#9467bd", "v")),
                        title=f"Muscle {m} pressure and valve actions", axes=_axes("valves"), **opts))
                self.torque = add_plot(gui,
                    (EMPTY,) * 3, (uplot.Series(label="t (s)"), _series("computed (Nm)", "#1f77b4", dash=[6, 4]),
                                   _series("muscles (Nm)", "#d62728")),
                    title="Torque", axes=_axes(), **opts)
                self.ps = add_plot(gui,
                    (EMPTY,) * 2, (uplot.Series(label="t (s)"), _series("p_s (Nm)", "#ff7f0e")),
                    title="Stiffness parameter p_s", axes=_axes(), **opts)
            with gui.add_folder("Run history"):
                form.local("history_run", lambda g, o: g.add_dropdown("Run", (NO_RUN,), initial_value=NO_RUN, order=o),
                           leased=False)
                self.refresh_button = gui.add_button("Refresh list")
                form.local("history_link", lambda g, o: g.add_markdown("", order=o), leased=False)
                # shared buttons: the click's browser says whose picked run to download
                self.dl_csv = gui.add_button("Download CSV")
                self.dl_mat = gui.add_button("Download MAT")
                self.dl_mcap = gui.add_button("Download MCAP")
                self.dl_pdf = gui.add_button("Download report (PDF)")
                self.dl_json = gui.add_button("Download report (JSON)")
            with gui.add_folder("Energy of the picked run"):
                form.local("history_energy", lambda g, o: g.add_markdown(energy_markdown(None), order=o), leased=False)
        # (run id by label, the picker's options, the label a changed list picks): replaced whole,
        # so a browser connecting during a refresh never sees one list with another's pick
        self._listing: tuple[dict[str, int], tuple[str, ...], str] = ({}, (NO_RUN,), NO_RUN)
        self._unfinished: frozenset[int] = frozenset()  # listed as queued or running
        self._plotted = (None, -1, 0.0)
        form.on_build.append(self._built)
        self.refresh_button.on_click(lambda _e: self.refresh_history())
        self.dl_csv.on_click(lambda e: self._download(e, "csv"))
        self.dl_mat.on_click(lambda e: self._download(e, "mat"))
        self.dl_mcap.on_click(lambda e: self._download(e, "mcap"))
        self.dl_pdf.on_click(lambda e: self._download(e, "pdf"))
        self.dl_json.on_click(lambda e: self._download(e, "json"))
        self.refresh_history()

    # -- live ----------------------------------------------------------------------------------------
    def update_live(self) -> bool:
        """Push the hub's window into the plots if it moved; True when it did."""
        run_id, w = self.ctx.service.hub.window(span_s=WINDOW_S)
        n = w.shape[0]
        last_t = float(w[-1, 0]) if n else 0.0
        key = (run_id, n, last_t)
        if n < 2 or key == self._plotted:
            return False
        self._plotted = key
        t = w[:, C["t_s"]]
        with self.ctx.server.atomic():
            self.angle.data = (t, w[:, C["theta_des_deg"]], w[:, C["theta_deg"]])
            for m, plot in zip((1, 2), self.muscles, strict=True):
                plot.data = (t, w[:, C[f"p{m}_des_bar"]], w[:, C[f"p{m}_bar"]], w[:, C[f"m{m}_inlets"]],
                             -w[:, C[f"m{m}_exhausts"]])
            self.torque.data = (t, w[:, C["torque_des_nm"]], w[:, C["torque_nm"]])
            self.ps.data = (t, w[:, C["ps_nm"]])
            self.live_text.content = f"Run **{run_id}**: t = {last_t:.2f} s"
        return True

    # -- history -------------------------------------------------------------------------------------
    def refresh_history(self, runs: list[dict] | None = None) -> None:
        """The stored runs (`runs`: as the caller just read them, else read here) into every
        browser's picker; a browser whose list changed gets the newest finished experiment
        picked (a valve test's stored run, for ppam identify, has no energy; a running one has
        none yet)."""
        if runs is None:
            runs = self.ctx.service.list_runs(HISTORY_RUNS)
        run_ids = {run_label(r): r["id"] for r in runs}
        options = tuple(run_ids) or (NO_RUN,)
        experiments = [r for r in runs if not _program_kind(r)]
        finished = [r for r in experiments if r["status"] in TERMINAL_STATUSES]
        self._listing = (run_ids, options, run_label((finished or experiments)[0]) if experiments else options[0])
        self._unfinished = frozenset(r["id"] for r in runs if r["status"] not in TERMINAL_STATUSES)
        shown: dict[int | None, str] = {}  # one read per picked run, however many browsers picked it
        for view in list(self.ctx.views.values()):
            self._show(view, shown)

    def settled(self, active_run_id: int | None) -> bool:
        """False while the list shows a run as unfinished that the rig no longer runs. The rig
        frees itself before it stores how a run ended (RigService._execute_run), so the list read when
        the rig went idle can still say "running"; it is read again until the record says how
        the run ended, or the newest run would never be picked."""
        return self._unfinished <= {active_run_id}

    def _built(self, view: FormView) -> None:
        view.handle("history_run").on_update(lambda event: self._picked(view, {}) if event.client is not None else None)
        self._show(view, {})

    def _show(self, view: FormView, shown: dict[int | None, str]) -> None:
        _, options, newest = self._listing
        picker = view.handle("history_run")
        if tuple(picker.options) != options:
            picker.options = options
            picker.value = newest
        self._picked(view, shown)

    def _picked_run_id(self, view: FormView) -> int | None:
        return self._listing[0].get(view.value("history_run"))

    def _picked(self, view: FormView, shown: dict[int | None, str]) -> None:
        run_id = self._picked_run_id(view)
        view.handle("history_link").content = (
            "" if run_id is None else f"[Review run {run_id} in the workspace](/workspace?run={run_id})")
        if run_id not in shown:
            shown[run_id] = self._energy(run_id)
        view.handle("history_energy").content = shown[run_id]

    def _energy(self, run_id: int | None) -> str:
        if run_id is None:
            return energy_markdown(None)
        try:
            return energy_markdown(self.ctx.service.get_run(run_id))
        except Exception as exc:  # noqa: BLE001 - the picker stays usable whatever one run's record says
            return f"Run {run_id}: {exc}"

    def _download(self, event: Any, kind: str) -> None:
        view = self.ctx.view(event.client)
        run_id = None if view is None else self._picked_run_id(view)
        if run_id is None:
            self.ctx.notify(event.client, "Download", "No run selected.", "yellow", 4.0)
            return
        file = self.ctx.service.download(run_id, kind)  # the same (streamed, queued) exports as HTTP
        event.client.send_file_download(file.filename, b"".join(file.body), save_immediately=True)
