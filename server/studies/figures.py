"""PNG figures of the studies, drawn like the thesis's (chapter 4.2) with units on every axis."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ppam_core.records import COLUMNS, SIGNAL_COLUMNS
from ppam_core.signals import valve_counts_of
from ppam_core.studies.bangbang_levels import BangBangLevelsResult
from ppam_core.studies.chirp import ENERGY_START_S, ChirpResult, instantaneous_frequency_hz
from ppam_core.studies.design import DesignResult
from ppam_core.studies.free_oscillation import FreeOscillationResult
from ppam_core.studies.inverted import InvertedResult
from ppam_core.studies.rig_experiments import SINE_START_S, RigExperimentsResult
from ppam_core.studies.robustness import RobustnessResult
from ppam_core.studies.sweep import SweepResult
from ppam_core.studies.table42 import FREQUENCY_HZ, Table42Result
from ppam_core.studies.thesis import TABLE_4_3

DPI = 110
CLAMP_MARK_FRACTION = 0.05  # sweep points where the pressure limit shaped the result


def col(records: np.ndarray, name: str) -> np.ndarray:
    return records[:, COLUMNS.index(name)]


def valve_counts(records: np.ndarray, muscle: int) -> tuple[np.ndarray, np.ndarray]:
    """Open inlet valves (0-2) and open exhaust valves (0, 2, 4; a signal drives a pair)."""
    return valve_counts_of(records[:, SIGNAL_COLUMNS], muscle)


def window(records: np.ndarray, t_from_s: float, t_to_s: float) -> np.ndarray:
    t = col(records, "t_s")
    return records[(t >= t_from_s) & (t <= t_to_s)]


def _subplots(rows: int = 1, cols: int = 1, figsize: tuple[float, float] = (8, 4.5), **kw):
    """A figure outside pyplot: no global backend or figure registry (Figure.savefig uses Agg)."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(rows, cols, **kw)


@dataclass(frozen=True)
class Margins:
    """Subplot placement in fractions of the figure (matplotlib's subplots_adjust)."""

    left: float
    right: float
    bottom: float
    top: float
    hspace: float


# The sweep's figure has the same labels whatever the sweep; placed by hand, it skips
# tight_layout's measuring of every text (0.2 s of the 235-run sweep's ~4 s). Room is left for
# five-digit tick labels (tests/test_studies_output.py checks that every text stays inside).
SWEEP_MARGINS = Margins(left=0.105, right=0.98, bottom=0.06, top=0.93, hspace=0.06)


def _save(fig: Figure, path: Path, rect: tuple[float, float, float, float] = (0, 0, 1, 1),
          margins: Margins | None = None) -> Path:
    """`rect` leaves room for a figure legend outside the axes; `margins` place the axes instead."""
    if margins is None:
        fig.tight_layout(rect=rect)
    else:
        fig.subplots_adjust(**asdict(margins))
    fig.savefig(path, dpi=DPI)
    return path


def _legend_in_headroom(ax: Axes, ncol: int = 2, fontsize: int = 8) -> None:
    """A legend in a band added above the data, so that it covers no curve."""
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.35 * (hi - lo))
    ax.legend(loc="upper right", ncol=ncol, fontsize=fontsize, framealpha=0.9)


def _label_axes(ax: Axes, xlabel: str, ylabel: str) -> None:
    """The thesis-style finish of a single plot: labelled axes with units, light grid, legend."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    _legend_in_headroom(ax)


def _pressure_axes(ax: Axes, rec: np.ndarray, muscle: int, label_prefix: str = "", legend: bool = True) -> None:
    t = col(rec, "t_s")
    ax.plot(t, col(rec, f"p{muscle}_bar"), label=f"{label_prefix}actual p{muscle}")
    ax.plot(t, col(rec, f"p{muscle}_des_bar"), "--", label=f"{label_prefix}required p{muscle}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"muscle {muscle} pressure (bar gauge)")
    ax.grid(True, alpha=0.3)
    if legend:
        _legend_in_headroom(ax)


def _valve_axes(ax: Axes, rec: np.ndarray, muscle: int, legend: bool = True) -> None:
    """Valve action as the thesis draws it: inlets upwards, exhausts downwards, closed = 0."""
    t = col(rec, "t_s")
    inlets, exhausts = valve_counts(rec, muscle)
    ax.step(t, inlets, where="post", color="tab:green", label="inlets open")
    ax.step(t, -exhausts, where="post", color="tab:red", label="exhausts open (down)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"muscle {muscle} valves (count)")
    ax.set_yticks([-4, -2, 0, 1, 2])
    ax.set_ylim(-4.6, 2.6)
    ax.grid(True, alpha=0.3)
    if legend:
        _legend_in_headroom(ax)


def pressure_figure(rec: np.ndarray, title: str, path: Path, zoom: tuple[float, float] | None = None) -> Path:
    """Pressures of both muscles with valve actions; an optional zoom column (two periods).

    One legend for the figure, below the plots (so it covers no curve); y labels on the left
    column only and x labels on the bottom row only, so nothing collides with the title."""
    columns = 2 if zoom else 1
    fig, axes = _subplots(4, columns, figsize=(6.5 * columns, 9.5), squeeze=False, sharex="col")
    views = [rec] + ([window(rec, *zoom)] if zoom else [])
    for c, view in enumerate(views):
        for m in (1, 2):
            _pressure_axes(axes[2 * (m - 1), c], view, m, legend=False)
            _valve_axes(axes[2 * (m - 1) + 1, c], view, m, legend=False)
        for r in range(4):
            if r < 3:
                axes[r, c].set_xlabel("")
            if c > 0:
                axes[r, c].set_ylabel("")
    if zoom:
        axes[0, 0].set_title("whole run", fontsize=10)
        axes[0, 1].set_title(f"two periods, {zoom[0]:g}–{zoom[1]:g} s", fontsize=10)
    handles = axes[0, 0].get_lines()[:2] + axes[1, 0].get_lines()[:2]
    fig.legend(handles, ["actual", "required", "inlets open (up)", "exhausts open (down)"],
               loc="lower center", ncol=4, fontsize=9, frameon=False)
    fig.suptitle(title)
    return _save(fig, path, rect=(0, 0.03, 1, 1))


# ---- sweep (Figure 4.8) ----------------------------------------------------------------------

def sweep_figure(result: SweepResult, path: Path) -> Path:
    fig, (ax_x, ax_v) = _subplots(2, 1, figsize=(8, 8), sharex=True)
    for fs in result.frequencies:
        ps = [r.ps_nm for r in fs.rows]
        (line,) = ax_x.plot(ps, [r.exergy_in_j for r in fs.rows], marker=".", label=f"{fs.frequency_hz:g} Hz")
        ax_v.plot(ps, [r.valve_total_ms for r in fs.rows], marker=".", color=line.get_color(),
                  label=f"{fs.frequency_hz:g} Hz")
        clamped = [r for r in fs.rows if r.pressure_clamped_fraction > CLAMP_MARK_FRACTION]
        ax_x.plot([r.ps_nm for r in clamped], [r.exergy_in_j for r in clamped], "x", color="k", ms=4)
        ax_v.plot([r.ps_nm for r in clamped], [r.valve_total_ms for r in clamped], "x", color="k", ms=4)
        for ax in (ax_x, ax_v):
            ax.axvline(fs.ps_calculated_nm, color=line.get_color(), ls=":", lw=1)
        thesis = TABLE_4_3.get(round(fs.frequency_hz, 6))
        if thesis is not None:  # the thesis's simulated optimum, on our curve
            for ax, values in ((ax_x, [r.exergy_in_j for r in fs.rows]), (ax_v, [r.valve_total_ms for r in fs.rows])):
                ax.plot([thesis[1]], [np.interp(thesis[1], ps, values)], marker="*", ms=13, color=line.get_color(),
                        mec="k", ls="none")
    ax_x.plot([], [], "k*", ms=10, label="thesis's optimum (Table 4.3)")
    ax_x.plot([], [], "kx", ms=5, label="desired pressure clamped")
    ax_x.set_ylabel("inlet exergy per period (J)")
    ax_v.set_ylabel("valve action per period, inlet + exhaust (ms)")
    ax_v.set_xlabel("stiffness parameter p_s (Nm)")
    for ax in (ax_x, ax_v):
        ax.grid(True, alpha=0.3)
        _legend_in_headroom(ax)
    clamp_abs = result.pressure_max_bar + 1.0
    ax_x.set_title(f"Figure 4.8: energy and valve action against p_s (dotted: our calculated p_s;\n"
                   f"★ the thesis's optimum on our curve; x: desired pressure at the {clamp_abs:g} bar abs clamp)",
                   fontsize=10)
    return _save(fig, path, margins=SWEEP_MARGINS)


# ---- table 4.2 (Figures 4.4-4.7) ------------------------------------------------------------

def table42_figures(result: Table42Result, out: Path) -> list[Path]:
    paths = []
    period_s = 1.0 / FREQUENCY_HZ

    fig, ax = _subplots(figsize=(8, 4.5))
    for ps, rec in result.free_records.items():
        ax.plot(col(rec, "t_s"), np.degrees(col(rec, "theta_rad")), label=f"closed muscles, p_s = {ps:g} Nm")
    rec = next(iter(result.free_records.values()))
    ax.plot(col(rec, "t_s"), np.degrees(col(rec, "theta_des_rad")), "k--", label=f"desired {FREQUENCY_HZ:g} Hz sine")
    _label_axes(ax, "time (s)", "joint angle θ (deg)")
    ax.set_title("Figure 4.4: unactuated oscillation with closed muscles")
    paths.append(_save(fig, out / "fig_4_4_closed_muscles.png"))

    fig, (ax_a, ax_w) = _subplots(2, 1, figsize=(8, 7), sharex=True)
    t0 = 4.0  # one period in the regime (the first period is settling, as in the thesis)
    for ps, rec in result.tracked_records.items():
        w = window(rec, t0, t0 + period_s)
        ax_a.plot(col(w, "t_s"), np.degrees(col(w, "theta_rad")), label=f"actual, p_s = {ps:g} Nm")
        ax_w.plot(col(w, "t_s"), np.degrees(col(w, "omega_rad_s")), label=f"actual, p_s = {ps:g} Nm")
    w = window(next(iter(result.tracked_records.values())), t0, t0 + period_s)
    ax_a.plot(col(w, "t_s"), np.degrees(col(w, "theta_des_rad")), "k--", label="desired")
    ax_w.plot(col(w, "t_s"), np.degrees(col(w, "omega_des_rad_s")), "k--", label="desired")
    ax_a.set_ylabel("joint angle θ (deg)")
    ax_w.set_ylabel("angular velocity dθ/dt (deg/s)")
    ax_w.set_xlabel("time (s)")
    for ax in (ax_a, ax_w):
        ax.grid(True, alpha=0.3)
        _legend_in_headroom(ax)
    ax_a.set_title("Figure 4.5: actual and desired joint angle and angular velocity")
    paths.append(_save(fig, out / "fig_4_5_angle_velocity.png"))

    for number, (ps, rec) in zip((6, 7), result.tracked_records.items(), strict=False):
        paths.append(pressure_figure(
            window(rec, period_s, rec[-1, 0]),
            f"Figure 4.{number}: actual and required pressure, p_s = {ps:g} Nm",
            out / f"fig_4_{number}_pressures_ps{ps:g}.png", zoom=(4.25, 4.25 + 2 * period_s),
        ))
    return paths


# ---- chirp (Figures 4.9, 4.11-4.14) ---------------------------------------------------------

def chirp_figures(result: ChirpResult, out: Path) -> list[Path]:
    paths = []
    const_label, online_label = result.cases[0].label, result.cases[1].label
    const, online = result.records[const_label], result.records[online_label]

    fig, axes = _subplots(4, 1, figsize=(9, 10), sharex=True)
    t = col(const, "t_s")
    axes[0].plot(t, np.degrees(col(const, "theta_rad")), label="actual")
    axes[0].plot(t, np.degrees(col(const, "theta_des_rad")), "--", label="desired")
    axes[0].set_ylabel("joint angle θ (deg)")
    _legend_in_headroom(axes[0])
    _pressure_axes(axes[1], const, 1)
    _valve_axes(axes[2], const, 1)
    axes[3].plot(t, instantaneous_frequency_hz(t, result.start_hz, result.end_hz, result.sweep_s))
    axes[3].set_ylabel("trajectory frequency (Hz)")
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"Figure 4.9: chirp {result.start_hz:g} → {result.end_hz:g} Hz, {const_label}")
    paths.append(_save(fig, out / "fig_4_9_chirp_constant_ps.png"))

    if result.stiffness:
        st = result.stiffness
        fig, axes = _subplots(3, 1, figsize=(8, 8), sharex=True)
        without = st["without_cot"]
        span = float(without.max() - without.min())
        lim = (float(without.min()) - 2 * span, float(without.max()) + 2 * span)
        axes[0].plot(st["t_s"], st["with_cot"], lw=0.8)
        axes[0].set_ylim(*lim)
        axes[0].set_ylabel("K̃ with cot term\n(4.4) (Nm/rad)")
        axes[1].plot(st["t_s"], st["cot_term"], lw=0.8, color="tab:red")
        axes[1].set_ylim(-2 * span, 2 * span)
        axes[1].set_ylabel("cot term\n(Nm/rad)")
        axes[2].plot(st["t_s"], without, color="tab:green")
        axes[2].set_ylabel("K̃ without it\n(4.5) (Nm/rad)")
        axes[2].set_xlabel("time (s)")
        for ax in axes:
            ax.grid(True, alpha=0.3)
        axes[0].set_title(f"Figure 4.10: required stiffness on the chirp {result.start_hz:g} → {result.end_hz:g} Hz;\n"
                          "the cot term (clipped here) is infinite at each turning point", fontsize=10)
        paths.append(_save(fig, out / "fig_4_10_stiffness_cot.png"))

    paths.append(pressure_figure(online, f"Figure 4.11: chirp with p_s changed online ({online_label})",
                                 out / "fig_4_11_chirp_online_ps.png"))
    paths.append(pressure_figure(const, f"Figure 4.12: chirp with a constant p_s ({const_label})",
                                 out / "fig_4_12_chirp_constant_ps.png"))

    fig, ax = _subplots(figsize=(8, 4.5))
    t = col(online, "t_s")
    freq = instantaneous_frequency_hz(t, result.start_hz, result.end_hz, result.sweep_s)
    sweeping = t <= result.sweep_s
    ax.plot(freq[sweeping], col(online, "ps_nm")[sweeping], lw=0.8, label="online p_s (every 2 ms sample)")
    f_ref, ps_ref = zip(*result.sine_ps_curve, strict=True)
    ax.plot(f_ref, ps_ref, "ko-", label="calculated constant p_s of a pure sine (3.13)")
    ax.axhline(result.cases[0].ps_mean_nm, color="tab:red", ls="--", label=const_label)
    _label_axes(ax, "trajectory frequency (Hz)", "stiffness parameter p_s (Nm)")
    ax.set_title("Figure 4.13: p_s against the frequency of the imposed trajectory")
    paths.append(_save(fig, out / "fig_4_13_ps_vs_frequency.png"))

    fig, (ax_in, ax_out) = _subplots(2, 1, figsize=(8, 7), sharex=True)
    for case in result.cases[1:]:
        rec = result.records[case.label]
        t = col(rec, "t_s")
        ts = t[1] - t[0]
        counted = t >= ENERGY_START_S  # the accounting window of the table, without the start transient
        for ax, which in ((ax_in, 0), (ax_out, 1)):
            opened = sum(valve_counts(rec, m)[which] for m in (1, 2))
            ax.plot(t[counted], np.cumsum(opened[counted]) * ts * 1e3, label=case.label)
    ax_in.set_ylabel("accumulated inlet valve action (ms)")
    ax_out.set_ylabel("accumulated exhaust valve action (ms)")
    ax_out.set_xlabel("time (s)")
    for ax in (ax_in, ax_out):
        ax.grid(True, alpha=0.3)
        _legend_in_headroom(ax)
    ax_in.set_title("Figure 4.14: valve action with a deliberate error on the online p_s")
    paths.append(_save(fig, out / "fig_4_14_ps_error.png"))
    return paths


# ---- robustness (Figures 4.1-4.3) ------------------------------------------------------------

def robustness_figures(result: RobustnessResult, out: Path) -> list[Path]:
    paths = []
    t_from, t_to = 0.5, 2.5  # the first period (settling) omitted, as in the thesis

    fig, (ax, ax_e) = _subplots(2, 1, figsize=(8, 6.5), sharex=True, gridspec_kw={"height_ratios": (3, 2)})
    for label, rec in result.records.items():
        w = window(rec, t_from, t_to)
        ax.plot(col(w, "t_s"), np.degrees(col(w, "theta_rad")), label=label)
        ax_e.plot(col(w, "t_s"), np.degrees(col(w, "theta_des_rad") - col(w, "theta_rad")), label=label)
    ax.plot(col(w, "t_s"), np.degrees(col(w, "theta_des_rad")), "k--", label="desired")
    ax.set_ylabel("joint angle θ (deg)")
    ax.grid(True, alpha=0.3)
    _legend_in_headroom(ax)
    ax_e.axhline(0.0, color="k", lw=0.5)
    _label_axes(ax_e, "time (s)", "error θ̃ − θ (deg)")
    ax.set_title("Figure 4.1: joint angle for perfect and erroneous model estimations\n"
                 "(the curves overlap: the panel below shows the tracking error)", fontsize=10)
    paths.append(_save(fig, out / "fig_4_1_angle.png"))

    fig, axes = _subplots(len(result.records), 1, figsize=(8, 7), sharex=True, squeeze=False)
    for ax, (label, rec) in zip(axes[:, 0], result.records.items(), strict=True):
        parts = result.torque_parts[label]
        t = col(rec, "t_s")
        keep = (t >= t_from) & (t <= t_to)
        ax.plot(t[keep], col(rec, "torque_des_nm")[keep], label="required torque")
        ax.plot(t[keep], col(rec, "torque_nm")[keep], label="applied torque")
        ax.plot(t[keep], parts.model_nm[keep], "--", label="model-based part")
        ax.plot(t[keep], parts.servo_nm[keep], ":", label="servo part")
        ax.set_ylabel("torque (Nm)")
        ax.set_title(label, fontsize=9)
        ax.grid(True, alpha=0.3)
        _legend_in_headroom(ax, ncol=4, fontsize=7)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("Figure 4.2: joint torques for perfect and erroneous model estimations")
    paths.append(_save(fig, out / "fig_4_2_torques.png"))

    rec = window(next(iter(result.records.values())), t_from, t_to)
    fig, (ax_p, ax_v) = _subplots(2, 1, figsize=(8, 6), sharex=True)
    _pressure_axes(ax_p, rec, 1)
    _valve_axes(ax_v, rec, 1)
    ax_p.set_title("Figure 4.3: muscle 1 pressure with valve action, perfect model")
    paths.append(_save(fig, out / "fig_4_3_muscle1_pressure.png"))
    return paths


# ---- free oscillation (Figure 4.21) ----------------------------------------------------------

def free_oscillation_figures(result: FreeOscillationResult, out: Path) -> list[Path]:
    paths = []
    fig, ax = _subplots(figsize=(9, 4.5))
    for ps, rec in sorted(result.records.items()):
        w = window(rec, result.release_s - 1.0, rec[-1, 0])
        ax.plot(col(w, "t_s"), np.degrees(col(w, "theta_rad")), label=f"p_s = {ps:g} Nm")
    ax.axvline(result.release_s, color="k", ls=":", lw=1, label="muscles closed")
    _label_axes(ax, "time (s)", "joint angle θ (deg)")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))  # beside the plot, over no curve
    ax.set_title(f"Figure 4.21: uncontrolled oscillation after {result.release_s:g} s of control "
                 f"({result.trajectory_hz:g} Hz trajectory)")
    paths.append(_save(fig, out / "fig_4_21_free_oscillation.png"))

    fig, ax = _subplots(figsize=(8, 4.5))
    ps = [c.ps_nm for c in result.cases]
    ax.plot(ps, [c.measured_hz for c in result.cases], "o-", label="simulated, first two free periods")
    ax.plot(ps, [c.linearised_hz for c in result.cases], "s--", label="linearised closed-muscle prediction")
    rig = [(c.ps_nm, c.thesis_hz) for c in result.cases if c.thesis_hz is not None]
    if rig:
        ax.plot(*zip(*rig, strict=True), "k^", label="thesis, physical pendulum (Figure 4.21)")
    ax.axhline(result.trajectory_hz, color="grey", ls=":", lw=1)
    ax.axvline(result.ps_calculated_nm, color="grey", ls=":", lw=1, label="calculated p_s (3.13)")
    _label_axes(ax, "stiffness parameter p_s (Nm)", "free oscillation frequency (Hz)")
    ax.set_title("Free oscillation frequency against p_s")
    paths.append(_save(fig, out / "fig_free_oscillation_frequency.png"))
    return paths


# ---- rig experiments (§4.3: Figures 4.15, 4.16, 4.18-4.21, Table 4.5) ------------------------

def _from_sine_start(rec: np.ndarray) -> np.ndarray:
    return col(rec, "t_s") - SINE_START_S


def _velocity_figure(result: RigExperimentsResult, k: int, title: str, path: Path) -> Path:
    case = result.velocity[k]
    rec = result.records[f"velocity_{k}"]
    used = col(rec, "omega_used_rad_s")
    t = _from_sine_start(rec)
    keep = (t >= 2.0) & (t <= 3.2)
    fig, (ax_w, ax_t, ax_p, ax_v) = _subplots(4, 1, figsize=(8, 9), sharex=True)
    ax_w.plot(t[keep], np.degrees(used[keep]), lw=0.8, label="used by the controller")
    ax_w.plot(t[keep], np.degrees(col(rec, "omega_rad_s")[keep]), "k--", lw=1, label="true")
    ax_w.set_ylabel("dθ/dt (deg/s)")
    ax_t.plot(t[keep], col(rec, "torque_des_nm")[keep], lw=0.8, label="computed torque")
    ax_t.set_ylabel("torque (Nm)")
    atm = 1.0
    ax_p.plot(t[keep], col(rec, "p1_bar")[keep] + atm, label="actual")
    ax_p.plot(t[keep], col(rec, "p1_des_bar")[keep] + atm, "--", label="required")
    ax_p.set_ylabel("muscle 1 p (bar abs)")
    inlets, exhausts = valve_counts(rec, 1)
    ax_v.step(t[keep], inlets[keep], where="post", color="tab:green", label="inlets open")
    ax_v.step(t[keep], -exhausts[keep], where="post", color="tab:red", label="exhausts open (down)")
    ax_v.set_yticks([-4, -2, 0, 1, 2])
    ax_v.set_ylabel("muscle 1 valves")
    ax_v.set_xlabel("time from the sine start (s)")
    for ax in (ax_w, ax_t, ax_p, ax_v):
        ax.grid(True, alpha=0.3)
        _legend_in_headroom(ax)
    ax_w.set_title(f"{title}: {case.label}, kp {case.kp:g}, kd {case.kd:g}\n"
                   f"velocity noise {case.velocity_noise_rms_deg_s:.1f} deg/s RMS, valve action "
                   f"{case.valve_total_ms:.0f} ms/period", fontsize=10)
    return _save(fig, path)


def _tracking_figure(result: RigExperimentsResult, path: Path) -> Path:
    """Figure 4.17: the tracking experiment of Figure 4.16 (1.75 Hz, p_s 14 Nm, filtered velocity,
    retuned gains) from the approach on: measured and desired angle, muscle 1's pressure; the
    first period tracks worst, its muscle deflating too slowly (L1446)."""
    case = result.velocity[2]
    rec = result.records["velocity_2"]
    t = _from_sine_start(rec)
    keep = (t >= -0.5) & (t <= 3.0)
    fig, (ax_a, ax_p) = _subplots(2, 1, figsize=(8, 6), sharex=True)
    ax_a.plot(t[keep], np.degrees(col(rec, "theta_rad")[keep]), label="measured")
    ax_a.plot(t[keep], np.degrees(col(rec, "theta_des_rad")[keep]), "k--", label="desired")
    ax_a.set_ylabel("joint angle θ (deg)")
    ax_p.plot(t[keep], col(rec, "p1_bar")[keep] + 1.0, label="measured")
    ax_p.plot(t[keep], col(rec, "p1_des_bar")[keep] + 1.0, "--", label="required")
    ax_p.set_ylabel("muscle 1 p (bar abs)")
    ax_p.set_xlabel("time from the sine start (s)")
    for ax in (ax_a, ax_p):
        ax.axvline(0.0, color="grey", ls=":", lw=1)
        ax.grid(True, alpha=0.3)
        _legend_in_headroom(ax)
    ax_a.set_title(f"Figure 4.17: measured and desired joint angle and muscle 1's pressure, 1.75 Hz, p_s 14 Nm\n"
                   f"({case.label}, kp {case.kp:g}, kd {case.kd:g})", fontsize=10)
    return _save(fig, path)


def rig_experiment_figures(result: RigExperimentsResult, out: Path) -> list[Path]:
    paths = [
        _velocity_figure(result, 0, "Figure 4.15", out / "fig_4_15_unfiltered_velocity.png"),
        _velocity_figure(result, 2, "Figure 4.16", out / "fig_4_16_filtered_velocity.png"),
        _tracking_figure(result, out / "fig_4_17_tracking.png"),
    ]

    rec = result.records[f"fig_4_20_ps{result.valve_windows[0].ps_nm:g}"]
    t = col(rec, "t_s")
    keep = t <= SINE_START_S + 2.0
    fig, (ax_a, ax_p) = _subplots(2, 1, figsize=(8, 6.5), sharex=True)
    ax_a.plot(t[keep], np.degrees(col(rec, "theta_rad")[keep]), label="actual")
    ax_a.plot(t[keep], np.degrees(col(rec, "theta_des_rad")[keep]), "k--", label="desired")
    ax_a.axvline(SINE_START_S, color="grey", ls=":", lw=1)
    ax_a.set_ylabel("joint angle θ (deg)")
    ax_p.plot(t[keep], col(rec, "p1_bar")[keep], label="muscle 1 actual")
    ax_p.plot(t[keep], col(rec, "p1_des_bar")[keep], "--", label="muscle 1 required")
    ax_p.plot(t[keep], col(rec, "ps_nm")[keep] / 10.0, ":", color="k", label="p_s / 10 (Nm)")
    ax_p.axvline(SINE_START_S, color="grey", ls=":", lw=1)
    ax_p.set_ylabel("gauge pressure (bar)")
    ax_p.set_xlabel("time (s); dotted line: the sine starts")
    for ax in (ax_a, ax_p):
        ax.grid(True, alpha=0.3)
        _legend_in_headroom(ax)
    ax_a.set_title("Figure 4.18: initial trajectory (quintic from rest, hold, raised p_s) and the sine", fontsize=10)
    paths.append(_save(fig, out / "fig_4_18_initial_trajectory.png"))

    fig, (ax_x, ax_v) = _subplots(2, 1, figsize=(8, 8), sharex=True)
    rows = [(o, f"{o.frequency_hz:g} Hz, {o.amplitude_deg:g}°") for o in result.table45]
    rows += [(o, f"{o.frequency_hz:g} Hz, {o.amplitude_deg:g}°") for o in result.amplitudes if o.amplitude_deg != 5.0]
    for o, label in rows:
        ps = [r.ps_nm for r in o.rows]
        ls = "-" if o.amplitude_deg == 5.0 else "--"
        (line,) = ax_x.plot(ps, [r.exergy_in_j for r in o.rows], ls, marker=".", ms=3, label=label)
        ax_v.plot(ps, [r.valve_total_ms for r in o.rows], ls, marker=".", ms=3, color=line.get_color(), label=label)
        if o.amplitude_deg == 5.0:
            for ax in (ax_x, ax_v):
                ax.axvline(o.ps_calculated_nm, color=line.get_color(), ls=":", lw=1)
            if o.thesis is not None:
                (lo, hi), _, _ = o.thesis
                ax_x.axvspan(lo - 0.25, hi + 0.25, color=line.get_color(), alpha=0.25)
    ax_x.set_yscale("log")
    ax_v.set_yscale("log")
    ax_x.set_ylabel("inlet exergy per period (J)")
    ax_v.set_ylabel("valve action per period (ms)")
    ax_v.set_xlabel("stiffness parameter p_s (Nm)")
    for ax in (ax_x, ax_v):
        ax.grid(True, alpha=0.3, which="both")
    fig.legend(*ax_x.get_legend_handles_labels(), loc="lower center", ncol=5, fontsize=8, frameon=False)
    ax_x.set_title("Figure 4.19 / Table 4.5 under rig conditions (dotted: calculated p_s;\n"
                   "shaded band: the rig's optimum, Table 4.5)", fontsize=10)
    paths.append(_save(fig, out / "fig_4_19_optimal_ps.png", rect=(0, 0.04, 1, 1)))

    n = len(result.valve_windows)
    fig, axes = _subplots(2, n, figsize=(4.2 * n, 6), sharex=True, squeeze=False)
    lo, hi = 1.32, 1.7
    for c, vw in enumerate(result.valve_windows):
        rec = result.records[f"fig_4_20_ps{vw.ps_nm:g}"]
        t = _from_sine_start(rec)
        keep = (t >= 0.5) & (t <= 2.5)
        ax_p, ax_v = axes[0, c], axes[1, c]
        ax_p.plot(t[keep], col(rec, "p1_bar")[keep] + 1.0, label="actual")
        ax_p.plot(t[keep], col(rec, "p1_des_bar")[keep] + 1.0, "--", label="required")
        inlets, exhausts = valve_counts(rec, 1)
        ax_v.step(t[keep], inlets[keep], where="post", color="tab:green", label="inlets")
        ax_v.step(t[keep], -exhausts[keep], where="post", color="tab:red", label="exhausts (down)")
        ax_v.set_yticks([-4, -2, 0, 1, 2])
        for ax in (ax_p, ax_v):
            ax.axvspan(lo, hi, color="grey", alpha=0.2)
            ax.grid(True, alpha=0.3)
        ax_p.set_title(f"p_s = {vw.ps_nm:g} Nm: {vw.window_valve_ms:.0f} ms of muscle 1\nvalve action in "
                       f"{lo:g}–{hi:g} s (grey)", fontsize=9)
        ax_v.set_xlabel("time from the sine start (s)")
    axes[0, 0].set_ylabel("muscle 1 p (bar abs)")
    axes[1, 0].set_ylabel("muscle 1 valves")
    handles = axes[0, 0].get_lines()[:2] + axes[1, 0].get_lines()[:2]
    fig.legend(handles, ["actual", "required", "inlets open (up)", "exhausts open (down)"],
               loc="lower center", ncol=4, fontsize=9, frameon=False)
    fig.suptitle("Figure 4.20: valve action and pressure at 1.75 Hz for the thesis's 19 and 30 Nm and our optimum",
                 fontsize=10)
    paths.append(_save(fig, out / "fig_4_20_valve_action.png", rect=(0, 0.05, 1, 1)))

    fig, ax = _subplots(figsize=(9, 4.5))
    for fs in result.free_swings:
        rec = result.records[f"free_ps{fs.ps_nm:g}"]
        t = _from_sine_start(rec)
        keep = t >= 9.0
        ax.plot(t[keep], np.degrees(col(rec, "theta_rad")[keep]),
                label=f"p_s = {fs.ps_nm:g} Nm: {fs.measured_hz:.2f} Hz (rig {fs.thesis_hz:g} Hz)")
    ax.axvline(10.0, color="k", ls=":", lw=1, label="muscles closed")
    _label_axes(ax, "time from the sine start (s)", "joint angle θ (deg)")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))  # beside the plot, over no curve
    ax.set_title("Figure 4.21, rig conditions: free swing after 10 s of control (1.75 Hz)", fontsize=10)
    paths.append(_save(fig, out / "fig_4_21_free_swing.png"))
    return paths


# ---- bang-bang levels (future work: L1185, L1479, L1572) -------------------------------------

def bangbang_levels_figure(result: BangBangLevelsResult, path: Path) -> Path:
    """Every level set tried: inlet exergy against tracking, per frequency; the bound dashed."""
    n = len(result.frequencies)
    fig, axes = _subplots(1, n, figsize=(4.2 * n, 4.2), squeeze=False)
    for ax, f in zip(axes[0], result.frequencies, strict=True):
        tried = [t for t in f.trials if t.levels_mbar is not None]
        ax.plot([t.rms_error_deg for t in tried], [t.exergy_in_j for t in tried], "o", color="C0", ms=4,
                alpha=0.6, label="levels tried")
        ax.plot(f.table_4_4.rms_error_deg, f.table_4_4.exergy_in_j, "ks", label="Table 4.4")
        ax.plot(f.best.rms_error_deg, f.best.exergy_in_j, "r*", ms=12, label="best within bound")
        ax.axvline(f.table_4_4.rms_error_deg, color="grey", ls="--", lw=1, label="tracking bound")
        ax.set_title(f"{f.frequency_hz:g} Hz, p_s = {f.ps_nm:.1f} Nm")
        _label_axes(ax, "RMS tracking error (deg)", "inlet exergy (J/period)")
    fig.suptitle("Bang-bang levels a…f under the rig's conditions: exergy against tracking")
    return _save(fig, path)


# ---- the joint's design characteristics (§2.2.2.3, Figures 2.7-2.9) ---------------------------

def _curves(ax: Axes, angles: tuple[float, ...], curves, styles: str = "-") -> None:
    for c in curves:
        ax.plot(angles, c.values, styles, label=c.label)


def design_figures(result: DesignResult, out: Path) -> list[Path]:
    a = result.angles_deg
    fig, (ax_d, ax_a) = _subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for ax, curves, title in ((ax_d, result.contraction_d, "changing d_i (α = 60°)"),
                              (ax_a, result.contraction_alpha, "changing α_i (d = 30 mm)")):
        _curves(ax, a, curves)
        for limit in (5.0, 35.0):
            ax.axhline(limit, color="k", ls=":", lw=1)
        ax.set_title(title)
        _label_axes(ax, "joint angle θ (deg)", "contraction of muscle 1 ε1 (%)")
    fig.suptitle("Figure 2.7: influence of d_i and α_i on the muscle contraction (limits 5 % and 35 %)")
    paths = [_save(fig, out / "fig_2_7_contraction.png")]

    def torque_pair(static, closed, title: str, path: Path) -> Path:
        fig, (ax_s, ax_c) = _subplots(1, 2, figsize=(11, 4.5))
        _curves(ax_s, a, static)
        ax_s.plot(a, np.abs(result.gravity.values), "k--", label="|M_g sin θ| (gravity)")
        ax_s.set_title("static torque, one muscle at the given pressure")
        _label_axes(ax_s, "joint angle θ (deg)", "torque (Nm)")
        _curves(ax_c, a, closed)
        ax_c.set_title("closed muscles, closed at 0°")
        _label_axes(ax_c, "joint angle θ (deg)", "restoring torque T (Nm)")
        fig.suptitle(title)
        return _save(fig, path)

    paths.append(torque_pair(result.static_d, result.closed_d,
                             "Figure 2.8: static (muscle 1 at 3 bar) and closed-muscle (3 bar) torque, changing d_i",
                             out / "fig_2_8_torque_d.png"))
    paths.append(torque_pair(result.static_design, result.closed_design,
                             "Figure 2.9: static and closed-muscle torque at 1, 2 and 3 bar (d = 30 mm, α = 60°, ε0 = 19 %)",
                             out / "fig_2_9_torque_design.png"))
    return paths


# ---- the inverted pendulum (L1574) -----------------------------------------------------------

def inverted_figure(result: InvertedResult, path: Path) -> Path:
    fig, (ax_e, ax_r) = _subplots(2, 1, figsize=(8, 7), sharex=True)
    for k, f in enumerate(result.frequencies):
        ps = [p.ps_nm for p in f.points]
        ax_e.plot(ps, [p.exergy_in_j for p in f.points], "o-", color=f"C{k}", label=f"{f.frequency_hz:g} Hz")
        ax_e.axvline(f.ps_calculated_nm, color=f"C{k}", ls=":", lw=1)
        ax_r.plot(ps, [p.rms_error_deg for p in f.points], "o-", color=f"C{k}", label=f"{f.frequency_hz:g} Hz")
    ax_e.set_title("Inverted pendulum: inlet exergy and tracking against p_s (dotted: calculated p_s)")
    _label_axes(ax_e, "", "inlet exergy (J/period)")
    _label_axes(ax_r, "stiffness parameter p_s (Nm)", "RMS tracking error (deg)")
    return _save(fig, path)
