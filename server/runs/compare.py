"""A stored run beside the offline simulation of its own configuration (ppam_core.simulate),
or beside another run: the differences as numbers.

Both records are sampled at t = k * sample_time_s from t = 0, so tick k of one is tick k of the
other; differences are taken over the ticks both have (an aborted run is shorter).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ppam_core.records import COL
from ppam_core.simulate import simulate
from server.runs.channels import channel_values
from server.runs.document import RunDocument
from server.runs.tables import LABELS


def _rms(x: np.ndarray) -> float | None:
    """None for no samples (e.g. a run that ends before the accounting window)."""
    return float(np.sqrt(np.mean(x**2))) if x.size else None


# (key, label, display channel)
DIFFERENCES = (("angle_deg", "angle (deg)", "theta_deg"),
               ("p1_bar_gauge", "muscle 1 pressure (bar gauge)", "p1_bar"),
               ("p2_bar_gauge", "muscle 2 pressure (bar gauge)", "p2_bar"))


def differences(a: np.ndarray, b: np.ndarray, start_s: float) -> dict[str, Any]:
    """RMS and max |a - b| of the angle (deg) and each muscle's pressure (bar gauge), over the
    common ticks and over those from `start_s` (the energy accounting window)."""
    n = min(a.shape[0], b.shape[0])
    a, b = a[:n], b[:n]
    window = a[:, COL["t_s"]] >= start_s - 1e-12
    out: dict[str, Any] = {"ticks_compared": n, "t_end_s": float(a[n - 1, COL["t_s"]]) if n else 0.0}
    for key, label, channel in DIFFERENCES:
        d = channel_values(a, channel) - channel_values(b, channel)
        # the display channel (GET /api/channels) lets the workspace recompute it over a zoom
        out[key] = {"label": label, "channel": channel, "rms": _rms(d),
                    "max_abs": float(np.max(np.abs(d))) if n else None, "rms_from_start_s": _rms(d[window])}
    return out


def energy_side_by_side(a: dict[str, Any] | None, b: dict[str, Any] | None) -> list[dict[str, Any]]:
    """Per-period air, exergy and valve action of two summaries, row by row (Table 4.2's order)."""
    pa = ((a or {}).get("energy") or {}).get("per_period")
    pb = ((b or {}).get("energy") or {}).get("per_period")
    rows = []
    for q, label in LABELS.items():
        ra, rb = (pa or {}).get(q), (pb or {}).get(q)
        if ra is None and rb is None:  # e.g. air drawn in: known only where the plant is simulated
            continue
        row: dict[str, Any] = {"quantity": q, "label": label, "a": ra, "b": rb, "difference_total": None}
        if ra and rb:
            row["difference_total"] = ra["total"] - rb["total"]
        rows.append(row)
    return rows


def compare_with_simulation(doc: RunDocument) -> tuple[dict[str, Any], np.ndarray]:
    """(numbers, the simulation's records) for a run; the simulation runs the run's stored
    configuration from the standard initial state (SPEC §6), as the simulated rig does."""
    sim = simulate(doc.config)
    sim_summary = sim.summary()
    numbers = {
        "run_id": doc.id,
        "run_summary": doc.summary,
        "simulation_summary": sim_summary,
        "differences": differences(doc.rows, sim.records, doc.config.energy.start_s),
        "energy": energy_side_by_side(doc.summary, sim_summary),
        "energy_columns": {"a": f"run {doc.id}", "b": "simulation"},
    }
    return numbers, sim.records


def compare_runs(a: RunDocument, b: RunDocument) -> dict[str, Any]:
    start = max(a.config.energy.start_s, b.config.energy.start_s)
    same_tick = a.config.controller.sample_time_s == b.config.controller.sample_time_s
    return {
        "run_ids": [a.id, b.id],
        "differences": differences(a.rows, b.rows, start) if same_tick else None,
        "energy": energy_side_by_side(a.summary, b.summary),
        "energy_columns": {"a": f"run {a.id}", "b": f"run {b.id}"},
    }
