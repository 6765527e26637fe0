"""Writing a study's results: NAME.json, NAME.md (ours beside the thesis's) and the PNG figures."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ppam_core.studies.chirp import ChirpResult
from ppam_core.studies.free_oscillation import FreeOscillationResult
from ppam_core.studies.robustness import RobustnessResult
from ppam_core.studies.sweep import SweepResult
from ppam_core.studies.table42 import Table42Result
from ppam_core.studies.thesis import TABLE_4_3
from server.runs.tables import LABELS

StudyResult = SweepResult | Table42Result | ChirpResult | RobustnessResult | FreeOscillationResult


def _num(x: float | None, digits: int = 1) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:.{digits}f}"


def _pct(ours: float, thesis: float | None) -> str:
    if thesis is None or thesis == 0:
        return "–"
    return f"{(ours - thesis) / thesis * 100:+.0f} %"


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
            _num(fs.ps_optimal_exergy_nm), _num(fs.ps_optimal_valve_nm), _num(thesis[1] if thesis else None),
        ])
    return "### Table 4.3: calculated and simulated optimal p_s\n\n" + _table(
        ["frequency (Hz)", "p_s calculated, ours (Nm)", "p_s calculated, thesis (Nm)",
         "p_s min. exergy, ours (Nm)", "p_s min. valve action, ours (Nm)", "p_s optimal, thesis (Nm)"], rows)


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
        parts.append(f"### Table 4.2, p_s = {case.ps_nm:g} Nm ({case.periods:.1f} periods accounted; "
                     f"tracking RMS {case.rms_error_deg:.3f} deg)\n\n" + _table(header, rows))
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
    return "### Tracking with a perfect and an erroneous model (2 Hz, 5 deg, p_s = 20 Nm)\n\n" + _table(
        ["model", "deviation", "RMS error (deg)", "max error (deg)", "RMS required − applied torque (Nm)",
         "RMS servo torque (Nm)", "inlet exergy per period (J)"], rows)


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


MARKDOWN = {
    SweepResult: sweep_markdown, Table42Result: table42_markdown, ChirpResult: chirp_markdown,
    RobustnessResult: robustness_markdown, FreeOscillationResult: free_oscillation_markdown,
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
    return sf.free_oscillation_figures(result, out_dir)


def write_study(name: str, result: StudyResult, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / f"{name}.json"
    json_path.write_text(json.dumps(json_document(result), indent=2))
    md_path = out_dir / f"{name}.md"
    md_path.write_text(markdown(result) + "\n")
    return [json_path, md_path, *figures(result, out_dir)]
