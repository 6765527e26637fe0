"""The run summary as rows and lines: the one source of the energy table (Table 4.2 layout) and
the loop line, rendered as plain text here, as Markdown in the dashboard and in the PDF report."""

from __future__ import annotations

from typing import Any

LABELS = {
    "air_in_mg": "Airflow input (mg)",
    "air_out_mg": "Airflow output (mg)",
    "exergy_in_j": "Exergy inlet (J)",
    "exergy_out_j": "Exergy outlet (J)",
    "valve_in_ms": "Inlet valve action (ms)",
    "valve_out_ms": "Outlet valve action (ms)",
    "air_drawn_mg": "Air drawn in, exhaust (mg)",  # known where the plant is simulated
}


def energy_rows(summary: dict[str, Any] | None) -> list[tuple[str, float, float, float]]:
    """(label, muscle 1, muscle 2, total) per period, in Table 4.2's order; none for a run that
    ended before energy.start_s. Air drawn in is known only where the plant is simulated."""
    if not summary or not summary.get("energy"):
        return []
    per = summary["energy"]["per_period"]
    return [(label, per[q]["muscle1"], per[q]["muscle2"], per[q]["total"]) for q, label in LABELS.items() if q in per]


def tracking_line(summary: dict[str, Any]) -> str:
    tr = summary["tracking"]
    return (f"Tracking error: RMS {tr['rms_error_deg']:.3f} deg, max {tr['max_error_deg']:.3f} deg; "
            f"mean p_s {summary['ps']['mean_nm']:.2f} Nm")


def loop_line(loop: dict[str, Any]) -> str:
    timing = f" ({loop['timing']} timing)" if loop.get("timing") else ""
    return (f"Loop: {loop.get('ticks')} ticks at {loop.get('period_s', 0) * 1e3:g} ms{timing}, {loop.get('missed')} missed, "
            f"jitter p99 {loop.get('jitter_p99_s', 0) * 1e6:.0f} us, max {loop.get('jitter_max_s', 0) * 1e6:.0f} us")


def energy_table(summary: dict[str, Any]) -> str:
    energy = summary["energy"]
    lines = [f"Per period ({energy['periods']:.2f} periods in the accounting window)", ""]
    lines.append(f"{'':26}{'Muscle 1':>11}{'Muscle 2':>11}{'Total':>11}")
    lines += [f"{label:26}{m1:11.2f}{m2:11.2f}{tot:11.2f}" for label, m1, m2, tot in energy_rows(summary)]
    lines += ["", tracking_line(summary)]
    if summary.get("loop"):
        lines.append(loop_line(summary["loop"]))
    return "\n".join(lines)
