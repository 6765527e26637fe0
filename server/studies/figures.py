"""PNG figures of the studies, drawn like the thesis's (chapter 4.2) with units on every axis."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ppam_core.records import COLUMNS, SIGNAL_COLUMNS
from ppam_core.signals import valve_counts_of
from ppam_core.studies.chirp import ENERGY_START_S, ChirpResult, instantaneous_frequency_hz
from ppam_core.studies.free_oscillation import FreeOscillationResult
from ppam_core.studies.robustness import RobustnessResult
from ppam_core.studies.sweep import SweepResult
from ppam_core.studies.table42 import FREQUENCY_HZ, Table42Result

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


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    return path


def _label_axes(ax: Axes, xlabel: str, ylabel: str) -> None:
    """The thesis-style finish of a single plot: labelled axes with units, light grid, legend."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)


def _pressure_axes(ax: Axes, rec: np.ndarray, muscle: int, label_prefix: str = "") -> None:
    t = col(rec, "t_s")
    ax.plot(t, col(rec, f"p{muscle}_bar"), label=f"{label_prefix}actual p{muscle}")
    ax.plot(t, col(rec, f"p{muscle}_des_bar"), "--", label=f"{label_prefix}required p{muscle}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"muscle {muscle} gauge pressure (bar)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)


def _valve_axes(ax: Axes, rec: np.ndarray, muscle: int) -> None:
    """Valve action as the thesis draws it: inlets upwards, exhausts downwards, closed = 0."""
    t = col(rec, "t_s")
    inlets, exhausts = valve_counts(rec, muscle)
    ax.step(t, inlets, where="post", color="tab:green", label="inlets open")
    ax.step(t, -exhausts, where="post", color="tab:red", label="exhausts open (down)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"muscle {muscle} valves (count)")
    ax.set_yticks([-4, -2, 0, 1, 2])
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)


def pressure_figure(rec: np.ndarray, title: str, path: Path, zoom: tuple[float, float] | None = None) -> Path:
    """Pressures of both muscles with valve actions; an optional zoom column (two periods)."""
    columns = 2 if zoom else 1
    fig, axes = _subplots(4, columns, figsize=(6.5 * columns, 9), squeeze=False, sharex="col")
    views = [rec] + ([window(rec, *zoom)] if zoom else [])
    for c, view in enumerate(views):
        for m in (1, 2):
            _pressure_axes(axes[2 * (m - 1), c], view, m)
            _valve_axes(axes[2 * (m - 1) + 1, c], view, m)
    fig.suptitle(title)
    return _save(fig, path)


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
    ax_x.set_ylabel("inlet exergy per period (J)")
    ax_v.set_ylabel("valve action per period, inlet + exhaust (ms)")
    ax_v.set_xlabel("stiffness parameter p_s (Nm)")
    for ax in (ax_x, ax_v):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    ax_x.set_title("Energy and valve action against p_s (dotted: calculated p_s; "
                 "x: desired pressure at the 4 bar abs clamp)", fontsize=10)
    return _save(fig, path)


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
        ax.legend(fontsize=8)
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
    axes[0].legend(fontsize=8)
    _pressure_axes(axes[1], const, 1)
    _valve_axes(axes[2], const, 1)
    axes[3].plot(t, instantaneous_frequency_hz(t, result.start_hz, result.end_hz, result.sweep_s))
    axes[3].set_ylabel("trajectory frequency (Hz)")
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"Figure 4.9: chirp {result.start_hz:g} → {result.end_hz:g} Hz, {const_label}")
    paths.append(_save(fig, out / "fig_4_9_chirp_constant_ps.png"))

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
        ax.legend(fontsize=8)
    ax_in.set_title("Figure 4.14: valve action with a deliberate error on the online p_s")
    paths.append(_save(fig, out / "fig_4_14_ps_error.png"))
    return paths


# ---- robustness (Figures 4.1-4.3) ------------------------------------------------------------

def robustness_figures(result: RobustnessResult, out: Path) -> list[Path]:
    paths = []
    t_from, t_to = 0.5, 2.5  # the first period (settling) omitted, as in the thesis

    fig, ax = _subplots(figsize=(8, 4.5))
    for label, rec in result.records.items():
        w = window(rec, t_from, t_to)
        ax.plot(col(w, "t_s"), np.degrees(col(w, "theta_rad")), label=label)
    ax.plot(col(w, "t_s"), np.degrees(col(w, "theta_des_rad")), "k--", label="desired")
    _label_axes(ax, "time (s)", "joint angle θ (deg)")
    ax.set_title("Figure 4.1: joint angle for perfect and erroneous model estimations")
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
        ax.legend(fontsize=7, ncol=2)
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
