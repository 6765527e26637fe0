"""The energy report of one run: a PDF (matplotlib) and its JSON twin.

Pages: (1) run, tracking, loop health and the Table-4.2-style energy table per muscle and
total; (2) tracking; (3) pressures desired/actual with valve actions; (4) p_s and torque over
time; (5) loop timing; (6) the configuration. Nothing is computed here beyond unit changes for
plotting: the numbers come from the run's summary (ppam_core's energy accounting).
"""

from __future__ import annotations

import io
import json
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display in the web process

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402

from server.runs.document import RunDocument  # noqa: E402
from server.runs.export import config_toml  # noqa: E402
from server.runs.tables import LABELS  # noqa: E402

A4_IN = (8.27, 11.69)
A4_LANDSCAPE_IN = (11.69, 8.27)


def report_json(doc: RunDocument) -> dict[str, Any]:
    """Everything the PDF states, machine-readable."""
    return {
        "run": doc.metadata(),
        "summary": doc.summary,
        "loop": doc.loop,
        "events": doc.events,
        "config": doc.config.model_dump(exclude_none=True),
    }


def report_json_text(doc: RunDocument) -> str:
    return json.dumps(report_json(doc), indent=2, default=float)


def energy_rows(summary: dict[str, Any] | None) -> list[tuple[str, float, float, float]]:
    """(label, muscle 1, muscle 2, total) per period, in Table 4.2's order."""
    if not summary or not summary.get("energy"):  # e.g. a run aborted before energy.start_s
        return []
    per = summary["energy"]["per_period"]
    # air drawn in is known only where the plant is simulated: a rig run has no such row
    return [(label, per[q]["muscle1"], per[q]["muscle2"], per[q]["total"]) for q, label in LABELS.items() if q in per]


def _summary_page(pdf: PdfPages, doc: RunDocument) -> None:
    fig = plt.figure(figsize=A4_IN)
    fig.text(0.08, 0.95, f"PPAM Lab energy report: run {doc.id}", fontsize=16, weight="bold")
    cfg = doc.config
    tr = cfg.trajectory
    lines = [
        f"Status: {doc.status}    Backend: {doc.backend}    Samples: {doc.rows.shape[0]}",
        f"Started {doc.created}, ended {doc.ended or '-'}",
        f"Trajectory: {tr.kind}, amplitude {tr.amplitude_deg:g} deg, offset {tr.offset_deg:g} deg, "
        f"{tr.frequency_hz:g} Hz" + (f" -> {tr.frequency_end_hz:g} Hz over {tr.sweep_s:g} s" if tr.kind == "chirp" else ""),
        f"Controller: kp {cfg.controller.kp:g}, kd {cfg.controller.kd:g}, ki {cfg.controller.ki:g}, "
        f"sample time {cfg.controller.sample_time_s * 1e3:g} ms, p_s mode {cfg.controller.ps_mode}"
        + (f" ({cfg.controller.ps_nm:g} Nm)" if cfg.controller.ps_mode == "constant" else ""),
        f"Duration {cfg.run.duration_s:g} s, energy accounted from {cfg.energy.start_s:g} s",
    ]
    s = doc.summary
    if s and s.get("energy") and s.get("tracking"):  # a run aborted early has {"energy": None, ...}
        t = s["tracking"]
        lines += [
            "",
            f"Tracking error: RMS {t['rms_error_deg']:.3f} deg, max {t['max_error_deg']:.3f} deg",
            f"Stiffness parameter p_s: mean {s['ps']['mean_nm']:.2f} Nm",
            f"Periods in the accounting window: {s['energy']['periods']:.2f}"
            + ("  (over the recorded part of an interrupted run)" if s.get("partial") else ""),
        ]
    else:
        lines += ["", "No energy summary: the recording ends before the accounting window starts."]
    loop = doc.loop or (s or {}).get("loop")
    if loop:
        lines += [
            "",
            f"Loop health: {loop.get('ticks', 0)} ticks at {loop.get('period_s', 0) * 1e3:g} ms, "
            f"{loop.get('missed', 0)} missed, jitter p99 {loop.get('jitter_p99_s', 0) * 1e6:.0f} us, "
            f"max {loop.get('jitter_max_s', 0) * 1e6:.0f} us",
        ]
    trips = [e for e in doc.events if e["kind"] in ("trip", "estop", "aborted", "interlock")]
    for e in trips[:6]:
        lines.append(f"Event at {e['t_s'] if e['t_s'] is not None else '-'} s: {e['kind']} {e['detail']}")
    fig.text(0.08, 0.90, "\n".join(lines), fontsize=9, va="top", family="monospace")

    rows = energy_rows(s)
    if rows:
        ax = fig.add_axes((0.08, 0.18, 0.84, 0.32))
        ax.axis("off")
        ax.set_title("Energy and control effort per period (cf. thesis Table 4.2)", fontsize=11)
        table = ax.table(
            cellText=[[f"{m1:.2f}", f"{m2:.2f}", f"{tot:.2f}"] for _, m1, m2, tot in rows],
            rowLabels=[r[0] for r in rows], colLabels=["Muscle 1", "Muscle 2", "Total"],
            loc="center", cellLoc="right",
        )
        table.scale(1.0, 1.6)
    pdf.savefig(fig)
    plt.close(fig)


def _time_figures(pdf: PdfPages, doc: RunDocument) -> None:
    if doc.rows.shape[0] == 0:
        return
    t = doc.column("t_s")
    deg = np.degrees

    fig, (a1, a2) = plt.subplots(2, 1, figsize=A4_LANDSCAPE_IN, sharex=True)
    a1.plot(t, deg(doc.column("theta_des_rad")), label="desired", lw=1.0)
    a1.plot(t, deg(doc.column("theta_rad")), label="actual", lw=1.0)
    a1.set_ylabel("angle (deg)")
    a1.legend(loc="upper right")
    a1.set_title("Tracking")
    a2.plot(t, deg(doc.column("theta_des_rad") - doc.column("theta_rad")), lw=0.8, color="C3")
    a2.set_ylabel("error (deg)")
    a2.set_xlabel("time (s)")
    _mark_energy_window(doc, (a1, a2))
    pdf.savefig(fig)
    plt.close(fig)

    fig, axes = plt.subplots(4, 1, figsize=A4_LANDSCAPE_IN, sharex=True,
                             gridspec_kw={"height_ratios": [3, 1, 3, 1]})
    for m, (ap, av) in enumerate(((axes[0], axes[1]), (axes[2], axes[3])), start=1):
        ap.plot(t, doc.column(f"p{m}_des_bar"), label="desired", lw=1.0)
        ap.plot(t, doc.column(f"p{m}_bar"), label="measured", lw=1.0)
        ap.set_ylabel(f"muscle {m} (bar g)")
        ap.legend(loc="upper right")
        inlets = doc.column(f"m{m}_inlet_a") + doc.column(f"m{m}_inlet_b")
        exhausts = doc.column(f"m{m}_exhaust_a") + doc.column(f"m{m}_exhaust_b")
        av.step(t, inlets, where="post", lw=0.8, label="inlets open")
        av.step(t, -exhausts, where="post", lw=0.8, label="exhausts open (neg.)")
        av.set_ylim(-2.5, 2.5)
        av.set_ylabel("valves")
        av.legend(loc="upper right", fontsize=7)
    axes[0].set_title("Pressures and valve actions")
    axes[-1].set_xlabel("time (s)")
    _mark_energy_window(doc, axes)
    pdf.savefig(fig)
    plt.close(fig)

    fig, (a1, a2) = plt.subplots(2, 1, figsize=A4_LANDSCAPE_IN, sharex=True)
    a1.plot(t, doc.column("ps_nm"), lw=1.0)
    a1.set_ylabel("p_s (Nm)")
    a1.set_title("Stiffness parameter p_s and torque")
    a2.plot(t, doc.column("torque_des_nm"), label="computed torque", lw=1.0)
    a2.plot(t, doc.column("torque_nm"), label="muscle torque", lw=1.0)
    a2.set_ylabel("torque (Nm)")
    a2.set_xlabel("time (s)")
    a2.legend(loc="upper right")
    _mark_energy_window(doc, (a1, a2))
    pdf.savefig(fig)
    plt.close(fig)


def _mark_energy_window(doc: RunDocument, axes: Any) -> None:
    for ax in axes:
        ax.axvline(doc.config.energy.start_s, color="0.6", ls="--", lw=0.8)
        ax.grid(True, alpha=0.3)


def _loop_page(pdf: PdfPages, doc: RunDocument) -> None:
    if doc.lateness_s.size == 0:
        return
    fig, (a1, a2) = plt.subplots(2, 1, figsize=A4_LANDSCAPE_IN)
    a1.hist(doc.lateness_s * 1e6, bins=80, log=True)
    a1.set_xlabel("tick start after its deadline (us)")
    a1.set_ylabel("ticks")
    a1.set_title("Loop health: period jitter and compute time")
    a2.hist(doc.compute_s * 1e6, bins=80, log=True, color="C1")
    a2.set_xlabel("read -> write compute time (us)")
    a2.set_ylabel("ticks")
    fig.tight_layout()
    pdf.savefig(fig)
    plt.close(fig)


def _config_page(pdf: PdfPages, doc: RunDocument) -> None:
    text = config_toml(doc.config)
    lines = text.splitlines()
    per_page = 95
    for start in range(0, len(lines), per_page):
        fig = plt.figure(figsize=A4_IN)
        fig.text(0.06, 0.97, "Configuration" + (" (continued)" if start else ""), fontsize=12, weight="bold")
        fig.text(0.06, 0.95, "\n".join(lines[start:start + per_page]), fontsize=6.5, va="top", family="monospace")
        pdf.savefig(fig)
        plt.close(fig)


def report_pdf(doc: RunDocument) -> bytes:
    buf = io.BytesIO()
    with PdfPages(buf, metadata={"Title": f"PPAM Lab run {doc.id}", "Creator": "PPAM Lab"}) as pdf:
        _summary_page(pdf, doc)
        _time_figures(pdf, doc)
        _loop_page(pdf, doc)
        _config_page(pdf, doc)
    return buf.getvalue()
