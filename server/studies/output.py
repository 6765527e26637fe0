"""Writing a study's results: NAME.json, NAME.md (ours beside the thesis's) and the PNG figures."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ppam_core.studies.bangbang_levels import LEVEL_NAMES, BangBangLevelsResult, LevelsTrial
from ppam_core.studies.chirp import ChirpResult
from ppam_core.studies.design import LINEAR_RANGE_DEG, THESIS_RANGE_DEG, DesignResult
from ppam_core.studies.free_oscillation import FreeOscillationResult
from ppam_core.studies.inverted import GAIN_TEST_HZ, HOLD_MAX_ERROR_DEG, InvertedResult
from ppam_core.studies.parameters import ParametersResult
from ppam_core.studies.rig_experiments import (
    FIG_4_20_WINDOW_S,
    SENSOR_NOISE_HZ,
    SILENCER_HZ,
    SILENCER_PS_NM,
    SINE_START_S,
    RigExperimentsResult,
)
from ppam_core.studies.robustness import RobustnessResult
from ppam_core.studies.sweep import FLOOR_MARGIN_J, SweepResult
from ppam_core.studies.table42 import Table42Result
from ppam_core.studies.thesis import FIGURE_4_3_IDLE_S, FIGURE_4_7_ERROR_MBAR, FIGURE_4_7_IDLE_S, TABLE_4_3
from server.runs.tables import LABELS

StudyResult = (SweepResult | Table42Result | ChirpResult | RobustnessResult | FreeOscillationResult
               | RigExperimentsResult | ParametersResult | BangBangLevelsResult | DesignResult | InvertedResult)


def _num(x: float | None, digits: int = 1) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:.{digits}f}"


def _pct(ours: float, thesis: float | None) -> str:
    if thesis is None or thesis == 0:
        return "–"
    return f"{(ours - thesis) / thesis * 100:+.0f} %"


def _stretches(intervals) -> str:
    return ", ".join(f"{a:.3f}–{b:.3f} s ({b - a:.3f} s)" for a, b in intervals)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def sweep_markdown(result: SweepResult) -> str:
    rows = []
    for fs in result.frequencies:
        thesis = TABLE_4_3.get(round(fs.frequency_hz, 6))
        rows.append([
            f"{fs.frequency_hz:g}", _num(fs.ps_calculated_nm), _num(thesis[0] if thesis else None),
            _num(fs.ps_optimal_exergy_nm), _num(fs.ps_optimal_valve_nm),
            f"{fs.ps_floor_nm[0]:g}–{fs.ps_floor_nm[1]:g}", _num(thesis[1] if thesis else None),
        ])
    return (f"### Table 4.3: calculated and simulated optimal p_s (clamp {result.pressure_max_bar:g} bar gauge)\n\n"
            + _table(["frequency (Hz)", "p_s calculated, ours (Nm)", "p_s calculated, thesis (Nm)",
                      "p_s min. exergy, ours (Nm)", "p_s min. valve action, ours (Nm)",
                      f"valley floor, exergy ≤ min + {FLOOR_MARGIN_J:g} J (Nm)", "p_s optimal, thesis (Nm)"], rows))


def table42_markdown(result: Table42Result) -> str:
    parts = []
    for case in result.cases:
        rows = []
        for q, label in LABELS.items():
            row = [label]
            for m in ("muscle1", "muscle2", "total"):
                thesis = case.thesis[q][m] if case.thesis and q in case.thesis else None
                row += [_num(case.per_period[q][m]), _num(thesis), _pct(case.per_period[q][m], thesis)]
            rows.append(row)
        header = ["per period"] + [f"{m} {w}" for m in ("muscle 1", "muscle 2", "total")
                                   for w in ("ours", "thesis", "diff")]
        idle = _stretches(case.idle_m1_s)
        parts.append(f"### Table 4.2, p_s = {case.ps_nm:g} Nm ({case.periods:.1f} periods accounted; "
                     f"tracking RMS {case.rms_error_deg:.3f} deg)\n\n" + _table(header, rows)
                     + f"\n\nMuscle 1's longest stretches without valve action: {idle}. Largest muscle 1 pressure "
                     f"error within 0.1 s of {FIGURE_4_7_ERROR_MBAR[0]:g} s: {case.p1_error_near_mbar:.0f} mbar."
                     + (f" Thesis (Figure 4.7, L1251/L1261/L1263): idle {_stretches(FIGURE_4_7_IDLE_S)}; "
                        f"{FIGURE_4_7_ERROR_MBAR[1]:g} mbar near {FIGURE_4_7_ERROR_MBAR[0]:g} s."
                        if case.ps_nm == 32.0 else ""))
    return "\n\n".join(parts)


def chirp_markdown(result: ChirpResult) -> str:
    rows = [[
        c.label, _num(c.ps_mean_nm), _num(c.accumulated["valve_in_ms"]["total"], 0),
        _num(c.accumulated["valve_out_ms"]["total"], 0), _num(c.accumulated["exergy_in_j"]["total"]),
        _num(c.accumulated["air_in_mg"]["total"], 0), _num(c.rms_error_deg, 3),
    ] for c in result.cases]
    head = (f"### Chirp {result.start_hz:g} → {result.end_hz:g} Hz over {result.sweep_s:g} s "
            "(accumulated over the accounting window, both muscles)\n\n")
    tail = (f"\n\nExhaust valve action, constant over online p_s: "
            f"**{result.exhaust_ratio_constant_over_online:.1f}×**; inlet: "
            f"{result.inlet_ratio_constant_over_online:.2f}×. The thesis shows this qualitatively "
            "(Figures 4.11, 4.12: valve action \"extremely decreased\"; no numbers printed).")
    return head + _table(["case", "mean p_s (Nm)", "inlet valve action (ms)", "exhaust valve action (ms)",
                          "inlet exergy (J)", "air in (mg)", "RMS error (deg)"], rows) + tail


def robustness_markdown(result: RobustnessResult) -> str:
    rows = [[
        c.label, ", ".join(f"{k} {v * 100:+.1f} %" for k, v in c.deviation.items() if v) or "none",
        _num(c.rms_error_deg, 3), _num(c.max_error_deg, 3), _num(c.torque_rms_gap_nm, 2), _num(c.servo_rms_nm, 2),
        _num(c.per_period["exergy_in_j"]["total"]),
    ] for c in result.cases]
    idle = [f"- {c.label}: muscle 1's longest stretches without valve action {_stretches(c.idle_m1_s)}"
            for c in result.cases]
    idle.append(f"- thesis (Figure 4.3, perfect model, L1213): {_stretches([FIGURE_4_3_IDLE_S])}")
    return "### Tracking with a perfect and an erroneous model (2 Hz, 5 deg, p_s = 20 Nm)\n\n" + _table(
        ["model", "deviation", "RMS error (deg)", "max error (deg)", "RMS required − applied torque (Nm)",
         "RMS servo torque (Nm)", "inlet exergy per period (J)"], rows) + "\n\n" + "\n".join(idle)


def free_oscillation_markdown(result: FreeOscillationResult) -> str:
    rows = [[
        f"{c.ps_nm:g}", _num(c.measured_hz, 3), _num(c.linearised_hz, 3),
        _pct(c.measured_hz, c.linearised_hz) if not math.isnan(c.measured_hz) else "–",
        _num(c.amplitude_deg, 1), _num(c.thesis_hz, 2),
    ] for c in result.cases]
    return (f"### Free oscillation after {result.release_s:g} s of control on a {result.trajectory_hz:g} Hz sine "
            f"(calculated p_s for it: {result.ps_calculated_nm:.1f} Nm)\n\n" + _table(
                ["p_s (Nm)", "measured, first two periods (Hz)", "linearised prediction (Hz)", "diff",
                 "free amplitude (deg)", "thesis, physical rig (Hz)"], rows))


def rig_experiments_markdown(result: RigExperimentsResult) -> str:
    parts = []
    g = sorted(result.gains, key=lambda x: (x.kp, x.kd))
    parts.append(
        f"### Servo gains retuned for the filtered velocity (L1444's rule)\n\nChosen: **kp = {result.kp:g} 1/s², "
        f"kd = {result.kd:g} 1/s** (least valve action summed over the Table 4.5 frequencies, 5°, each at "
        f"its calculated p_s, among the stable pairs whose worst RMS error is no larger than with the untuned "
        f"kp = {result.untuned_kp:g}, kd = {result.untuned_kd:g}). The thesis prints no values.\n\n" + _table(
            ["kp (1/s²)", "kd (1/s)", "worst RMS error (deg)", "worst max error (deg)",
             "valve action, sum (ms/period)", "inlet exergy, sum (J/period)"],
            [[f"{x.kp:g}", f"{x.kd:g}", _num(x.rms_error_deg, 3), _num(x.max_error_deg, 2), _num(x.valve_total_ms, 0),
              _num(x.exergy_in_j, 2)] for x in g]))
    rows = []
    for o in result.table45:
        exp = "–" if o.thesis is None else (f"{o.thesis[0][0]:g}" if o.thesis[0][0] == o.thesis[0][1]
                                            else f"{o.thesis[0][0]:g}–{o.thesis[0][1]:g}")
        rows.append([f"{o.frequency_hz:g}", _num(o.ps_optimal_exergy_nm), _num(o.ps_optimal_valve_nm), exp,
                     _num(o.ps_calculated_nm), _num(o.thesis[1] if o.thesis else None),
                     _num(o.thesis[2] if o.thesis else None), _num(o.exergy_at_optimum_j, 2)])
    parts.append("### Table 4.5: optimal p_s under rig conditions (5°)\n\n" + _table(
        ["frequency (Hz)", "min. exergy, ours (Nm)", "min. valve action, ours (Nm)", "experimental, thesis (Nm)",
         "calculated, ours (Nm)", "calculated, thesis (Nm)", "simulated, thesis (Nm)", "exergy at optimum (J/period)"],
        rows))
    parts.append("### Figure 4.19: the amplitude's effect (1.75 Hz)\n\n" + _table(
        ["amplitude (deg)", "calculated p_s (Nm)", "min. exergy p_s (Nm)", "min. valve action p_s (Nm)",
         "exergy at optimum (J/period)"],
        [[f"{o.amplitude_deg:g}", _num(o.ps_calculated_nm), _num(o.ps_optimal_exergy_nm), _num(o.ps_optimal_valve_nm),
          _num(o.exergy_at_optimum_j, 2)] for o in result.amplitudes]))
    lo, hi = FIG_4_20_WINDOW_S
    parts.append(f"### Figure 4.20: valve action in {lo:g}–{hi:g} s after the sine start (1.75 Hz)\n\n" + _table(
        ["p_s (Nm)", "muscle 1 (ms)", "both muscles (ms)", "muscle 1 longest idle stretch (s)", "mean p1 (bar abs)"],
        [[f"{w.ps_nm:g}", _num(w.window_valve_ms, 0), _num(w.window_valve_ms_both, 0),
          f"{w.longest_idle_s[0]:.3f}–{w.longest_idle_s[1]:.3f} ({w.longest_idle_s[1] - w.longest_idle_s[0]:.3f})",
          _num(w.mean_p1_abs_bar, 2)] for w in result.valve_windows]))
    parts.append("### Figure 4.21: free swing after 10 s of control (1.75 Hz)\n\n" + _table(
        ["p_s (Nm)", "ours, first two periods (Hz)", "thesis, rig (Hz)", "diff"],
        [[f"{f.ps_nm:g}", _num(f.measured_hz, 3), _num(f.thesis_hz, 2), f"{f.relative_difference * 100:+.1f} %"]
         for f in result.free_swings]))
    parts.append("### Figures 4.15/4.16: unfiltered against filtered velocity (1.75 Hz, p_s = 14 Nm)\n\n" + _table(
        ["case", "velocity noise (deg/s RMS)", "valve action (ms/period)", "time with 4 exhausts or 2 inlets open",
         "RMS error (deg)"],
        [[v.label, _num(v.velocity_noise_rms_deg_s), _num(v.valve_total_ms, 0), f"{v.full_valves_fraction * 100:.1f} %",
          _num(v.rms_error_deg, 3)] for v in result.velocity]))
    i = result.initial
    parts.append(
        f"### Figure 4.18: the initial trajectory (sine from t = {SINE_START_S:g} s)\n\n"
        f"Max error in the first period {i.first_period_max_error_deg:.2f}° against {i.regime_max_error_deg:.2f}° "
        f"in the regime; muscle 1 starts the sine at {i.p1_at_sine_start_bar:.2f} bar gauge where "
        f"{i.p1_required_at_sine_start_bar:.2f} bar is required; all four exhausts of muscle 1 open for "
        f"{i.full_exhaust_s_first_period * 1e3:.0f} ms in the first period.")
    parts.append(f"### Pressure noise ({SENSOR_NOISE_HZ:g} Hz)\n\n" + _table(
        ["noise (mbar)", "RMS error (deg)", "valve action (ms/period)", "exergy in (J/period)"],
        [[f"{c.noise_mbar:g}", _num(c.rms_error_deg, 3), _num(c.valve_total_ms, 0), _num(c.exergy_in_j, 2)]
         for c in result.sensor_noise]))
    parts.append(f"### The exhaust silencer and the thesis's remedies ({SILENCER_HZ:g} Hz, p_s = {SILENCER_PS_NM:g} Nm)\n\n"
                 + _table(["silencer C (Std.l/min/bar)", "outlet valves", "approach p_s (Nm)",
                           "first period max error (deg)", "all exhausts open, first period (ms)", "RMS error (deg)",
                           "exergy in (J/period)", "valve action (ms/period)"],
                          [["none" if c.silencer_c is None else f"{c.silencer_c:g}", str(c.outlet_valves),
                            f"{c.approach_ps_nm:g}", _num(c.first_period_max_error_deg, 2),
                            _num(c.full_exhaust_s_first_period * 1e3, 0), _num(c.regime_rms_error_deg, 3),
                            _num(c.exergy_in_j, 2), _num(c.valve_total_ms, 0)] for c in result.silencer]))
    parts.append("### The chirp (1.5 → 2 Hz) with constant and online p_s, under the rig's conditions\n\n" + _table(
        ["p_s", "mean p_s (Nm)", "RMS error (deg)", "max error (deg)", "exergy in (J/period)", "valve action (ms/period)"],
        [[c.label, _num(c.ps_mean_nm, 1), _num(c.rms_error_deg, 3), _num(c.max_error_deg, 2), _num(c.exergy_in_j, 2),
          _num(c.valve_total_ms, 0)] for c in result.chirp]))
    return "\n\n".join(parts)


def parameters_markdown(result: ParametersResult) -> str:
    m0 = result.model[0]
    keys42 = list(m0.table42_relative)
    head = ["change"] + [f"p_s calc. {f:g} Hz" for f in m0.ps_relative_to_thesis] + [
        "Table 4.2 " + k.replace("_mg", "").replace("_j", "").replace("@", " @ ") + " Nm" for k in keys42]
    rows = [[m.label] + [f"{v * 100:+.1f} %" for v in m.ps_relative_to_thesis.values()]
            + [f"{m.table42_relative[k] * 100:+.0f} %" for k in keys42] for m in result.model]
    parts = ["### Single changes against Tables 4.3 and 4.2 together (ours − thesis) / thesis\n\n" + _table(head, rows)]
    p0 = result.pneumatic[0]
    keys = list(p0.table42_relative)
    prow = [[p.label, _num(p.four_exhausts_ms, 0), _num(p.two_inlets_ms, 0),
             "–" if p.first_four_exhausts_hz is None else f"{p.first_four_exhausts_hz:.2f}",
             _num(p.worst_pressure_error_mbar, 0), _num(p.valve_out_ms, 0)]
            + [f"{p.table42_relative[k] * 100:+.0f} %" for k in keys] for p in result.pneumatic]
    parts.append("### L1306: four exhausts on the chirp at a constant 21 Nm (from 0.5 s)\n\n" + _table(
        ["change", "4 exhausts open (ms)", "2 inlets open (ms)", "first at (Hz)", "worst pressure error (mbar)",
         "exhaust valve action (ms)"] + ["Table 4.2 " + k.replace("@", " @ ") + " Nm" for k in keys], prow))
    mg = result.margin
    parts.append(f"Steepest required fall of p1 on the chirp: {mg.required_fall_bar_s:.2f} bar/s at "
                 f"{mg.at_pressure_bar:.2f} bar gauge; one open exhaust pair vents there at "
                 f"{mg.one_pair_fall_bar_s:.2f} bar/s.")
    return "\n\n".join(parts)


def _levels(trial: LevelsTrial) -> str:
    if trial.levels_mbar is None:
        return "Table 4.4"
    return " / ".join(f"{v:g}" for v in trial.levels_mbar)


def bangbang_levels_markdown(result: BangBangLevelsResult) -> str:
    parts = [f"### Bang-bang levels of least inlet exergy, RMS error within Table 4.4's (kp = {result.kp:g} 1/s², "
             f"kd = {result.kd:g} 1/s, {result.rounds} rounds, factors {', '.join(f'{x:g}' for x in result.factors)})"]
    rows = []
    for f in result.frequencies:
        for label, t in (("Table 4.4", f.table_4_4), ("start", f.start), ("best", f.best)):
            rows.append([f"{f.frequency_hz:g}", f"{f.ps_nm:.1f}", label, _levels(t), f"{t.exergy_in_j:.2f}",
                         f"{t.rms_error_deg:.3f}", f"{t.valve_ms:.1f}"])
    parts.append(_table(["frequency (Hz)", "p_s (Nm)", "levels", f"{'/'.join(LEVEL_NAMES)} (mbar)",
                         "exergy in (J/period)", "RMS error (deg)", "valve action (ms/period)"], rows))
    parts.append(_table(["frequency (Hz)", "search started from Table 4.4", "levels tried", "saving against Table 4.4"],
                        [[f"{f.frequency_hz:g}", f.start_set, str(len(f.trials) - 1), f"{f.saving * 100:.0f} %"]
                         for f in result.frequencies]))
    return "\n\n".join(parts)


def design_markdown(result: DesignResult) -> str:
    ends = (min(result.angles_deg), max(result.angles_deg))

    def edge(angle: float) -> str:  # the grid's end: the usable range goes on beyond it
        return (f"≤ {angle:g}" if angle == ends[0] else f"≥ {angle:g}") if angle in ends else _num(angle)

    parts = [f"### Figure 2.7: muscle 1's contraction over ±{THESIS_RANGE_DEG:g}° and the angles within 5–35 %",
             _table(["design", "contraction min (%)", "contraction max (%)", "5–35 % from (deg)", "to (deg)"],
                    [[r.label, f"{r.min_pct:.1f}", f"{r.max_pct:.1f}", edge(r.usable_from_deg), edge(r.usable_to_deg)]
                     for r in result.ranges]),
             f"### Figures 2.8/2.9: closed-muscle torque, closed at 0° (least-squares line over ±{LINEAR_RANGE_DEG:g}°)",
             _table(["pressure at closing (bar gauge)", "stiffness, slope (Nm/rad)", "largest deviation from the line"],
                    [[f"{c.pressure_bar:g}", f"{c.stiffness_nm_rad:.1f}", f"{c.worst_deviation_pct:.1f} %"]
                     for c in result.linearity]),
             f"Static torque at 3 bar: the muscle that must pull (the more contracted one) lifts the mass "
             f"(M_g sin θ, at most {result.max_gravity_nm:.1f} Nm over ±{THESIS_RANGE_DEG:g}°) within "
             f"±{result.lift_limit_deg:g}°."]
    return "\n\n".join(parts)


def inverted_markdown(result: InvertedResult) -> str:
    rows = []
    for f in result.frequencies:
        best = next(p for p in f.points if p.ps_nm == f.ps_optimal_nm)
        rows.append([f"{f.frequency_hz:g}", f"{f.ps_calculated_nm:.1f}", f"{f.ps_calculated_upright_nm:.1f}",
                     f"{f.ps_optimal_nm:g}", f"{best.exergy_in_j:.2f}", f"{best.rms_error_deg:.3f}",
                     f"{best.valve_ms:.1f}"])
    parts = ["### Inverted pendulum, sine 5°, constant p_s (least inlet exergy among the runs within "
             f"{HOLD_MAX_ERROR_DEG:g}° of the trajectory)",
             _table(["frequency (Hz)", "p_s calculated, inverted (Nm)", "p_s calculated, hanging (Nm)",
                     "p_s min. exergy (Nm)", "exergy in (J/period)", "RMS error (deg)", "valve action (ms/period)"], rows),
             f"### Which gains hold it ({GAIN_TEST_HZ:g} Hz, every p_s of the grid)",
             _table(["kp (1/s²)", "kd (1/s)", f"p_s held within {HOLD_MAX_ERROR_DEG:g}° (Nm)", "worst max error (deg)"],
                    [[f"{g.kp:g}", f"{g.kd:g}", ", ".join(f"{p:g}" for p in g.held_ps_nm) or "none",
                      f"{g.worst_max_error_deg:.2f}"] for g in result.gains]),
             "Least p_s of the grid with a statically stable closed-muscle joint: "
             + (f"{result.least_stable_ps_nm:g} Nm." if result.least_stable_ps_nm is not None else "none.")]
    return "\n\n".join(parts)


MARKDOWN = {
    SweepResult: sweep_markdown, Table42Result: table42_markdown, ChirpResult: chirp_markdown,
    RobustnessResult: robustness_markdown, FreeOscillationResult: free_oscillation_markdown,
    RigExperimentsResult: rig_experiments_markdown, ParametersResult: parameters_markdown,
    BangBangLevelsResult: bangbang_levels_markdown, DesignResult: design_markdown,
    InvertedResult: inverted_markdown,
}


def markdown(result: StudyResult) -> str:
    return MARKDOWN[type(result)](result)


def json_document(result: StudyResult) -> dict[str, Any]:
    """The study's JSON with NaN/inf replaced by null, so that every JSON parser accepts it."""
    return _finite(result.to_json())


def _finite(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def figures(result: StudyResult, out_dir: Path) -> list[Path]:
    # matplotlib is imported only when figures are wanted: it costs ~0.5 s of start-up.
    from server.studies import figures as sf

    if isinstance(result, SweepResult):
        return [sf.sweep_figure(result, out_dir / "fig_4_8_sweep.png")]
    if isinstance(result, Table42Result):
        return sf.table42_figures(result, out_dir)
    if isinstance(result, ChirpResult):
        return sf.chirp_figures(result, out_dir)
    if isinstance(result, RobustnessResult):
        return sf.robustness_figures(result, out_dir)
    if isinstance(result, RigExperimentsResult):
        return sf.rig_experiment_figures(result, out_dir)
    if isinstance(result, ParametersResult):
        return []  # tables only
    if isinstance(result, InvertedResult):
        return [sf.inverted_figure(result, out_dir / "fig_inverted_sweep.png")]
    if isinstance(result, DesignResult):
        return sf.design_figures(result, out_dir)
    if isinstance(result, BangBangLevelsResult):
        return [sf.bangbang_levels_figure(result, out_dir / "fig_bangbang_levels.png")]
    return sf.free_oscillation_figures(result, out_dir)


def write_study(name: str, result: StudyResult, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / f"{name}.json"
    json_path.write_text(json.dumps(json_document(result), indent=2))
    md_path = out_dir / f"{name}.md"
    md_path.write_text(markdown(result) + "\n")
    return [json_path, md_path, *figures(result, out_dir)]
