"""The energy report of one run as a PDF (matplotlib); its JSON twin is server.runs.report.

Pages: (1) the run: outcome, the software that recorded it (ppam version, git commit), trajectory
and controller, the energy table in Table 4.2's layout, tracking, loop health, the gains
timeline and the events in words; (2) joint angle and angular velocity, desired and actual
(cf. thesis Figure 4.5); (3) each muscle's gauge pressure, required and actual, with its valve
actions (cf. Figures 4.6 and 4.7: the whole run on the left, the last two periods on the right);
(4) p_s and torque; (5) loop timing against run time, with the run's events; then every event
when page 1 cannot hold them, and the full configuration. The run's events (trip, gain change,
stop, valve test) are marked on every time axis.

Nothing is computed here beyond unit changes for plotting: the numbers come from the run's
summary (ppam_core's energy accounting).
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Iterable, Iterator
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display in the web process

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from ppam_core.signals import SIGNAL_NAMES  # noqa: E402
from server.runs.channels import open_valves  # noqa: E402
from server.runs.document import RunDocument  # noqa: E402
from server.runs.events import GAIN, OTHER, STOP, TRIP, VALVE_TEST, outcome, timeline  # noqa: E402
from server.runs.export import config_toml  # noqa: E402
from server.runs.report import gains_timeline  # noqa: E402
from server.runs.tables import energy_rows, loop_line, tracking_line  # noqa: E402

A4_IN = (8.27, 11.69)
A4_LANDSCAPE_IN = (11.69, 8.27)
MARK_COLORS = {TRIP: "#d62728", GAIN: "#ff7f0e", STOP: "#9467bd", VALVE_TEST: "#17becf"}
EVENTS_ON_PAGE_1 = 12
DESIRED = {"color": "#1f77b4", "ls": "--", "lw": 1.0}
ACTUAL = {"color": "#d62728", "ls": "-", "lw": 1.0}
# The pages' texts carry user text (disc names, operator names, notes, events): "$...$" in it is
# printed as typed, never parsed as mathtext (which fails the whole report on e.g. "$\\foo{$")
AS_TYPED = {"parse_math": False}



def software_line(versions: dict[str, Any]) -> str:
    if not versions:
        return "Software: not recorded (run stored by an older version)"
    git = str(versions.get("git") or "unknown")
    rest = ", ".join(f"{k} {versions[k]}" for k in ("python", "numpy", "numba") if k in versions)
    return f"Software: PPAM Lab {versions.get('ppam', '?')}, git commit {git[:12]}" + (f" ({rest})" if rest else "")


def _fmt_t(t: float | None, estimated: bool) -> str:
    return "   -   " if t is None else f"{'~' if estimated else ' '}{t:6.2f} s"


def summary_figure(doc: RunDocument, events: list[dict[str, Any]]) -> Figure:
    """Page 1 (the events that do not fit go to the events page)."""
    fig = plt.figure(figsize=A4_IN)
    fig.text(0.07, 0.955, f"PPAM Lab energy report: run {doc.id}", fontsize=16, weight="bold", **AS_TYPED)
    cfg = doc.config
    tr, ctl = cfg.trajectory, cfg.controller
    lines = [
        f"Outcome: {outcome(doc.status, doc.stop, doc.events)}",
        f"Backend: {doc.backend}    Samples: {doc.stored_samples} ({doc.stored_samples * ctl.sample_time_s:.2f} s)"
        + (f"  (plots: every {doc.stride}th)" if doc.stride > 1 else ""),
        f"Started {doc.created}, ended {doc.ended or '-'}",
        software_line(doc.versions),
        f"Trajectory: {tr.kind}, amplitude {tr.amplitude_deg:g} deg, offset {tr.offset_deg:g} deg, "
        f"{tr.frequency_hz:g} Hz" + (f" -> {tr.frequency_end_hz:g} Hz over {tr.sweep_s:g} s" if tr.kind == "chirp" else ""),
        f"Controller: sample time {ctl.sample_time_s * 1e3:g} ms, p_s mode {ctl.ps_mode}"
        + (f" ({ctl.ps_nm:g} Nm)" if ctl.ps_mode == "constant" else "")
        + f", pressure limit {ctl.pressure_max_bar:g} bar gauge",
        f"Duration {cfg.run.duration_s:g} s, energy accounted from {cfg.energy.start_s:g} s",
    ]
    s = doc.summary
    if s and s.get("energy") and s.get("tracking"):  # a run aborted early has {"energy": None, ...}
        lines += [
            tracking_line(s),
            f"Periods in the accounting window: {s['energy']['periods']:.2f}"
            + ("  (over the recorded part of an interrupted run)" if s.get("partial") else ""),
        ]
    else:
        lines.append("No energy summary: the recording ends before the accounting window starts.")
    loop = doc.loop or (s or {}).get("loop")
    if loop:
        lines.append(loop_line(loop))
    wrapped = [w for line in lines for w in textwrap.wrap(line, 100, subsequent_indent="    ")]
    fig.text(0.07, 0.935, "\n".join(wrapped), fontsize=8.5, va="top", family="monospace", **AS_TYPED)

    rows = energy_rows(s)
    if rows:
        ax = fig.add_axes((0.07, 0.555, 0.86, 0.17))
        ax.axis("off")
        ax.set_title("Energy and control effort per period (cf. thesis Table 4.2)", fontsize=10, loc="left")
        table = ax.table(
            cellText=[[label, f"{m1:.2f}", f"{m2:.2f}", f"{tot:.2f}"] for label, m1, m2, tot in rows],
            colLabels=["", "Muscle 1", "Muscle 2", "Total"], colWidths=[0.46, 0.18, 0.18, 0.18],
            cellLoc="right", bbox=(0.0, 0.0, 1.0, 1.0),  # the table fills this axes: it cannot leave the page
        )
        table.auto_set_font_size(False)
        table.set_fontsize(8.5)
        for (r, c), cell in table.get_celld().items():
            if c == 0:
                cell.set_text_props(ha="left")
            if r == 0:
                cell.set_text_props(weight="bold")

    gains = gains_timeline(doc)
    block = ["Gains timeline (PID):"] + [
        f"  {_fmt_t(g['t_s'], False)}  kp {g['kp']:g}, kd {g['kd']:g}, ki {g['ki']:g}  ({g['source']})"
        for g in gains
    ]
    shown = events[:EVENTS_ON_PAGE_1]
    block += ["", f"Events ({len(events)}; ~ = time from the wall clock):"]
    for e in shown:
        block += textwrap.wrap(f"{_fmt_t(e['t_s'], e['estimated'])}  {e['text']}", 100, initial_indent="  ",
                               subsequent_indent="             ")
    if len(events) > len(shown):
        block.append(f"  ... {len(events) - len(shown)} more on the events page")
    fig.text(0.07, 0.52, "\n".join(block), fontsize=8, va="top", family="monospace", **AS_TYPED)
    return fig


def _mark(axes: Any, doc: RunDocument, events: list[dict[str, Any]], legend_ax: Any = None) -> None:
    """The energy window's start and the run's events on every time axis."""
    seen: set[str] = set()
    for ax in axes:
        ax.axvline(doc.config.energy.start_s, color="0.6", ls=":", lw=0.8)
        for e in events:
            if e["t_s"] is None or e["category"] == OTHER:
                continue
            label = e["category"] if ax is legend_ax and e["category"] not in seen else None
            if label:
                seen.add(e["category"])
            ax.axvline(e["t_s"], color=MARK_COLORS[e["category"]], lw=1.0, ls="-.", label=label)
        ax.grid(True, alpha=0.3)


def _last_periods(doc: RunDocument, t: np.ndarray, periods: float = 2.0) -> tuple[float, float]:
    tr = doc.config.trajectory
    f = tr.frequency_end_hz if tr.kind == "chirp" and tr.frequency_end_hz else tr.frequency_hz
    end = float(t[-1])
    return max(float(t[0]), end - periods / f), end


def angle_figure(doc: RunDocument, events: list[dict[str, Any]]) -> Figure:
    t = doc.column("t_s")
    deg = np.degrees
    fig, axes = plt.subplots(2, 2, figsize=A4_LANDSCAPE_IN, sharex="col", gridspec_kw={"width_ratios": [2, 1]})
    zoom = _last_periods(doc, t)
    for col in (0, 1):
        a, v = axes[0, col], axes[1, col]
        a.plot(t, deg(doc.column("theta_des_rad")), label="desired", **DESIRED)
        a.plot(t, deg(doc.column("theta_rad")), label="actual", **ACTUAL)
        v.plot(t, deg(doc.column("omega_des_rad_s")), label="desired", **DESIRED)
        v.plot(t, deg(doc.column("omega_used_rad_s")), label="actual", **ACTUAL)  # the true one is NaN on the card
        v.set_xlabel("time (s)")
        if col == 1:
            a.set_xlim(*zoom)
    axes[0, 0].set_ylabel("joint angle (deg)")
    axes[1, 0].set_ylabel("angular velocity (deg/s)")
    axes[0, 0].set_title("Actual and desired joint angle and angular velocity (cf. Figure 4.5)", loc="left")
    axes[0, 1].set_title("last two periods", loc="left", fontsize=9)
    _mark(axes.flat, doc, events, legend_ax=axes[0, 0])
    axes[0, 0].legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return fig


def pressure_figure(doc: RunDocument, events: list[dict[str, Any]]) -> Figure:
    t = doc.column("t_s")
    fig, axes = plt.subplots(4, 2, figsize=A4_LANDSCAPE_IN, sharex="col",
                             gridspec_kw={"height_ratios": [3, 1, 3, 1], "width_ratios": [2, 1]})
    zoom = _last_periods(doc, t)
    valves = open_valves(np.column_stack([doc.column(name) for name in SIGNAL_NAMES]))
    for m in (1, 2):
        for col in (0, 1):
            ap, av = axes[2 * (m - 1), col], axes[2 * (m - 1) + 1, col]
            ap.plot(t, doc.column(f"p{m}_des_bar"), label="required", **DESIRED)
            ap.plot(t, doc.column(f"p{m}_bar"), label="actual", **ACTUAL)
            av.step(t, valves[f"m{m}_inlets"], where="post", lw=0.8, color="#2ca02c", label="inlet valves open")
            av.step(t, -valves[f"m{m}_exhausts"], where="post", lw=0.8, color="#9467bd",
                    label="exhaust valves open (negative)")
            av.set_ylim(-4.6, 2.6)
            av.set_yticks([-4, -2, 0, 1, 2])
            if col == 0:
                ap.set_ylabel(f"muscle {m}\n(bar gauge)")
                av.set_ylabel("valves")
            else:
                ap.set_xlim(*zoom)
    for col in (0, 1):
        axes[-1, col].set_xlabel("time (s)")
    axes[0, 0].set_title("Actual and required gauge pressure in muscle 1 and 2, with the valve actions "
                         "(cf. Figures 4.6, 4.7)", loc="left", fontsize=10)
    axes[0, 1].set_title("last two periods", loc="left", fontsize=9)
    _mark(axes.flat, doc, events, legend_ax=axes[0, 0])
    axes[0, 0].legend(loc="upper right", fontsize=7)
    axes[1, 0].legend(loc="upper right", fontsize=6, ncol=2)
    fig.tight_layout()
    return fig


def ps_torque_figure(doc: RunDocument, events: list[dict[str, Any]]) -> Figure:
    t = doc.column("t_s")
    fig, (a1, a2) = plt.subplots(2, 1, figsize=A4_LANDSCAPE_IN, sharex=True)
    a1.plot(t, doc.column("ps_nm"), lw=1.0, color="#ff7f0e")
    a1.set_ylabel("p_s (Nm)")
    a1.set_title("Stiffness parameter p_s and torque", loc="left")
    a2.plot(t, doc.column("torque_des_nm"), label="computed torque", **DESIRED)
    a2.plot(t, doc.column("torque_nm"), label="muscle torque", **ACTUAL)
    a2.set_ylabel("torque (Nm)")
    a2.set_xlabel("time (s)")
    _mark((a1, a2), doc, events, legend_ax=a2)
    a2.legend(loc="upper right", fontsize=7)
    return fig


def loop_figure(doc: RunDocument, events: list[dict[str, Any]]) -> Figure | None:
    """Each tick's end relative to its deadline against run time: a tick ending more than one
    period after its deadline is a missed deadline (the loop's count), and sustained misses trip
    the loop ("overrun"), so the figure and the events tell the same story."""
    n = min(doc.lateness_s.size, doc.rows.shape[0])
    if n == 0 or not np.isfinite(doc.compute_s[:n]).any():  # a valve test's stored run keeps no tick timing
        return None
    period = doc.config.controller.sample_time_s
    t = doc.column("t_s")[:n]
    end_late_ms = (doc.lateness_s[:n] + doc.compute_s[:n]) * 1e3
    fig, (a1, a2) = plt.subplots(2, 1, figsize=A4_LANDSCAPE_IN, gridspec_kw={"height_ratios": [3, 2]})
    a1.plot(t, end_late_ms, lw=0.6, color="C0", label="tick end after its deadline")
    a1.axhline(period * 1e3, color="#d62728", lw=0.8, ls="--", label=f"one period ({period * 1e3:g} ms): missed above")
    a1.set_yscale("symlog", linthresh=max(period * 1e3 / 10, 1e-3))
    a1.set_xlabel("time (s)")
    a1.set_ylabel("ms")
    missed = int(np.sum(end_late_ms > period * 1e3))
    a1.set_title(f"Loop timing: {missed} of {n} ticks ended more than a period late "
                 f"(loop's count: {(doc.loop or {}).get('missed', '-')})", loc="left")
    _mark((a1,), doc, events, legend_ax=a1)
    a1.legend(loc="upper right", fontsize=7)
    a2.hist(doc.compute_s[:n] * 1e6, bins=80, log=True, color="C1")
    a2.set_xlabel("read -> write compute time (us)")
    a2.set_ylabel("ticks")
    fig.tight_layout()
    return fig


CONFIG_LINES_PER_PAGE = 95


def text_figures(title: str, lines: list[str], fontsize: float = 6.5, per_page: int = CONFIG_LINES_PER_PAGE) -> Iterator[Figure]:
    for start in range(0, max(len(lines), 1), per_page):
        fig = plt.figure(figsize=A4_IN)
        fig.text(0.06, 0.97, title + (" (continued)" if start else ""), fontsize=12, weight="bold", **AS_TYPED)
        fig.text(0.06, 0.95, "\n".join(lines[start:start + per_page]), fontsize=fontsize, va="top", family="monospace",
                 **AS_TYPED)
        yield fig


def report_figures(doc: RunDocument) -> Iterator[Figure]:
    """The report's pages, in order (each closed by the caller)."""
    events = timeline(doc.events)
    yield summary_figure(doc, events)
    if doc.rows.shape[0]:
        yield angle_figure(doc, events)
        yield pressure_figure(doc, events)
        yield ps_torque_figure(doc, events)
    loop = loop_figure(doc, events)
    if loop is not None:
        yield loop
    if len(events) > EVENTS_ON_PAGE_1:
        lines = [w for e in events for w in textwrap.wrap(
            f"{_fmt_t(e['t_s'], e['estimated'])}  {e['category']}: {e['text']}", 120, subsequent_indent="             ")]
        yield from text_figures("Events", lines, fontsize=7, per_page=85)
    notes = [w for p in doc.config_problems for w in textwrap.wrap(f"NOTE: {p}", 120, subsequent_indent="      ")]
    yield from text_figures("Configuration (every key, as resolved for this run)",
                            [*notes, *([""] if notes else []), *config_toml(doc.config).splitlines()])


def report_pdf(doc: RunDocument) -> bytes:
    return pages_pdf(report_figures(doc), doc.id)


def pages_pdf(figures: Iterable[Figure], run_id: int | None) -> bytes:
    """The report's pages, one figure each, as one PDF; each figure is closed once saved."""
    buf = io.BytesIO()
    with PdfPages(buf, metadata={"Title": f"PPAM Lab run {run_id}", "Creator": "PPAM Lab"}) as pdf:
        for fig in figures:
            pdf.savefig(fig)
            plt.close(fig)
    return buf.getvalue()
