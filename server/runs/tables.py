"""Plain-text tables for the terminal."""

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


def energy_table(summary: dict[str, Any]) -> str:
    energy = summary["energy"]
    lines = [f"Per period ({energy['periods']:.2f} periods in the accounting window)", ""]
    lines.append(f"{'':26}{'Muscle 1':>11}{'Muscle 2':>11}{'Total':>11}")
    for key, label in LABELS.items():
        if key not in energy["per_period"]:
            continue
        row = energy["per_period"][key]
        lines.append(f"{label:26}{row['muscle1']:11.2f}{row['muscle2']:11.2f}{row['total']:11.2f}")
    tr = summary["tracking"]
    lines += [
        "",
        f"Tracking error: RMS {tr['rms_error_deg']:.3f} deg, max {tr['max_error_deg']:.3f} deg",
        f"Stiffness parameter p_s: mean {summary['ps']['mean_nm']:.2f} Nm",
    ]
    if "loop" in summary:
        lp = summary["loop"]
        lines.append(
            f"Loop: {lp['ticks']} ticks at {lp['period_s'] * 1e3:g} ms, {lp['missed']} missed, "
            f"jitter p99 {lp['jitter_p99_s'] * 1e6:.0f} us, max {lp['jitter_max_s'] * 1e6:.0f} us"
        )
    return "\n".join(lines)
