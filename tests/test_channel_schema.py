"""The display channels are declared once (server/runs/channels.py): the live window, the
workspace's default plots, colours and line styles, and the comparison's difference rows all
come from that declaration."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ppam_core.records import COL, COLUMNS, SIGNAL_COLUMNS
from server.runs.channels import (
    BY_NAME,
    CHANNELS,
    catalog,
    channel_values,
    idle_telemetry,
    telemetry_in_units,
    with_valve_counts,
)
from server.runs.compare import DIFFERENCES, differences
from server.web.telemetry_hub import WINDOW_CHANNELS

STATIC = Path(__file__).resolve().parents[1] / "server" / "web" / "static"


def test_the_workspace_script_spells_no_channel_name() -> None:
    script = (STATIC / "workspace.js").read_text()
    spelled = [c.name for c in CHANNELS if re.search(rf"""["'`]{re.escape(c.name)}["'`]""", script)]
    assert spelled == []


def test_the_default_plots_are_the_thesis_figures_four_panels_in_order() -> None:
    plots: dict[str, list[str]] = {}
    for c in catalog():
        if c["plot"]:
            plots.setdefault(c["plot"], []).append(c["name"])
    assert list(plots) == ["Angle", "Muscle 1 pressure and valve actions", "Muscle 2 pressure and valve actions",
                           "Torque and stiffness parameter"]
    assert plots["Angle"] == ["theta_des_deg", "theta_deg"]
    assert plots["Muscle 1 pressure and valve actions"] == ["p1_des_bar", "p1_bar", "m1_inlets", "m1_exhausts"]


def test_desired_channels_are_dashed_and_only_exhausts_are_drawn_negative() -> None:
    assert {c.name for c in CHANNELS if c.desired} == {n for n in BY_NAME if "_des_" in n}
    assert {c.name for c in CHANNELS if c.drawn_negative} == {"m1_exhausts", "m2_exhausts"}
    assert all(re.fullmatch(r"#[0-9a-f]{6}", c.color) for c in CHANNELS)


def test_a_live_sample_carries_every_channel_of_the_window_with_the_stored_runs_values() -> None:
    rng = np.random.default_rng(3)
    row = rng.normal(size=len(COLUMNS))
    row[SIGNAL_COLUMNS] = [1, 0, 1, 0, 0, 1, 0, 1]
    msg = with_valve_counts(telemetry_in_units({"kind": "telemetry", "row": row.tolist()}))  # as the hub does
    assert set(WINDOW_CHANNELS) <= set(msg)
    for c in CHANNELS:
        assert msg[c.name] == channel_values(row.reshape(1, -1), c.name)[0]


def test_each_difference_row_names_a_display_channel_and_its_label() -> None:
    rows = np.zeros((5, len(COLUMNS)))
    rows[:, COL["t_s"]] = np.arange(5) * 0.002
    out = differences(rows, rows, 0.0)
    for key, label, channel in DIFFERENCES:
        assert out[key]["channel"] in BY_NAME and out[key]["channel"] == channel
        assert out[key]["label"] == label and out[key]["rms"] == 0.0


def test_the_idle_sample_carries_only_measured_display_channels() -> None:
    msg = idle_telemetry(1.5, 0.1, 0.2, 0.3, [0] * 8, False, "idle")
    shown = {k for k in msg if k in BY_NAME}
    assert shown == {"theta_deg", "p1_bar", "p2_bar"} and not any(BY_NAME[k].desired for k in shown)
    assert msg["run_id"] is None and msg["theta_deg"] == np.degrees(0.1)
