"""`ppam study design`: Figures 2.7-2.9 from the joint and muscle model (§2.2.2.3)."""

from __future__ import annotations

import json

import pytest

from ppam_core.config import load_config
from ppam_core.studies.design import run_design
from server.studies.output import write_study


@pytest.fixture(scope="module")
def design():
    return run_design(load_config())


def test_at_the_design_values_the_contraction_stays_near_5_to_35_percent_over_35_degrees(design):
    chosen = next(r for r in design.ranges if r.label == "d = 30 mm, α = 60°")
    assert chosen.min_pct == pytest.approx(7.3, abs=0.05) and chosen.max_pct == pytest.approx(35.1, abs=0.05)
    # a longer leverage arm widens the swing of the contraction (Figure 2.7, left)
    spans = [r.max_pct - r.min_pct for r in design.ranges[:len(design.contraction_d)]]
    assert spans == sorted(spans)


def test_the_closed_muscle_torque_is_nearly_linear_within_20_degrees_and_stiffer_at_higher_pressure(design):
    assert all(c.worst_deviation_pct < 5.0 for c in design.linearity)
    stiffness = [c.stiffness_nm_rad for c in design.linearity]
    assert stiffness == sorted(stiffness) and stiffness[0] > 0


def test_the_design_study_writes_its_json_markdown_and_three_figures(design, tmp_path):
    written = write_study("design", design, tmp_path)
    assert sorted(p.name for p in written) == ["design.json", "design.md", "fig_2_7_contraction.png",
                                                "fig_2_8_torque_d.png", "fig_2_9_torque_design.png"]
    assert json.loads((tmp_path / "design.json").read_text())["lift_limit_deg"] == design.lift_limit_deg
