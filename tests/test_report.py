"""Energy report PDF/JSON and MAT export of a run, from a real simulation."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from mat_reader import load_mat

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.records import COLUMNS
from ppam_core.simulate import simulate
from server.runs.document import RunDocument, summary_of_recorded
from server.runs.events import timeline
from server.runs.export import config_toml
from server.runs.mat_export import mat_bytes
from server.runs.report import report_json
from server.runs.tables import LABELS, energy_rows


@pytest.fixture(scope="module")
def pdf():
    """server.runs.report_pdf, imported here: with it matplotlib, ~0.9 s of CPU for every test
    worker that collects this module without running it."""
    from server.runs import report_pdf

    return report_pdf


@pytest.fixture(scope="module")
def doc() -> RunDocument:
    cfg = with_updates(ExperimentConfig(), {"run": {"duration_s": 3.0}, "energy": {"start_s": 1.0}})
    result = simulate(cfg)
    summary = result.summary()
    summary["loop"] = {"period_s": 0.002, "ticks": 1500, "missed": 0, "jitter_p99_s": 5e-5, "jitter_max_s": 9e-5}
    rng = np.random.default_rng(0)
    return RunDocument(
        id=7, status="done", backend="sim", created="2024-01-01T00:00:00.000", ended="2024-01-01T00:00:03.000",
        config=cfg, rows=result.records, summary=summary, loop=summary["loop"],
        lateness_s=np.abs(rng.normal(0, 2e-5, result.records.shape[0])),
        compute_s=np.abs(rng.normal(1e-4, 1e-5, result.records.shape[0])),
        events=[
            {"id": 1, "t_s": 0.0, "wall": "2024-01-01T00:00:00.000", "kind": "start",
             "detail": {"ticks": 1500, "period_s": 0.002}},
            {"id": 2, "t_s": 1.25, "wall": "2024-01-01T00:00:01.250", "kind": "set_gains",
             "detail": {"kp": 300.0, "kd": 30.0, "ki": 0.0, "tick": 625}},
            # an operator action has no run time: placed by its wall-clock offset from the start, 2.5 s
            {"id": 3, "t_s": None, "wall": "2024-01-01T00:00:02.500", "kind": "audit",
             "detail": {"action": "valve_test", "who": "ana", "muscle": 1, "signal": "inlet_a"}},
            {"id": 4, "t_s": 2.75, "wall": "2024-01-01T00:00:02.750", "kind": "set_gains",
             "detail": {"kp": 350.0, "kd": 35.0, "ki": 1.0, "tick": 1375}},
            {"id": 5, "t_s": 2.9, "wall": "2024-01-01T00:00:02.900", "kind": "trip",
             "detail": {"reason": "pressure_limit", "muscle": 1, "p_bar_abs": 4.6}},
        ],
        versions={"ppam": "0.1.0", "git": "0123456789abcdef0123", "python": "3.11.7"},
    )


def test_pdf_is_a_multi_page_pdf(pdf, doc: RunDocument) -> None:
    pdf_bytes = pdf.report_pdf(doc)
    assert pdf_bytes.startswith(b"%PDF")
    # summary, angle, pressures, p_s/torque, loop timing, then the configuration (as many pages as it needs)
    config_pages = -(-len(config_toml(doc.config).splitlines()) // pdf.CONFIG_LINES_PER_PAGE)
    assert len(re.findall(rb"/Type\s*/Page\b", pdf_bytes)) == 5 + config_pages


def _texts(fig) -> list[str]:
    """Every string drawn on a figure: figure texts, titles, axis labels, tick labels, legends, tables."""
    out = [t.get_text() for t in fig.texts]
    for ax in fig.axes:
        out += [ax.get_title(loc) for loc in ("left", "center", "right")] + [ax.get_xlabel(), ax.get_ylabel()]
        legend = ax.get_legend()
        if legend is not None:
            out += [t.get_text() for t in legend.get_texts()]
        for table in ax.tables:
            out += [c.get_text().get_text() for c in table.get_celld().values()]
    return out


def test_energy_table_lies_inside_the_page_with_its_row_labels(pdf, doc: RunDocument) -> None:
    fig = pdf.summary_figure(doc, timeline(doc.events))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    (table,) = [t for ax in fig.axes for t in ax.tables]
    cells = table.get_celld()
    per = doc.summary["energy"]["per_period"]
    labels = [cells[r, 0].get_text().get_text() for r in range(1, len(per) + 1)]
    assert labels == [label for q, label in LABELS.items() if q in per]
    page = fig.bbox
    for cell in cells.values():
        box = cell.get_window_extent(renderer)
        assert page.x0 <= box.x0 and box.x1 <= page.x1 and page.y0 <= box.y0 and box.y1 <= page.y1
        text = cell.get_text().get_window_extent(renderer)
        assert box.x0 - 1 <= text.x0 and text.x1 <= box.x1 + 1  # no label runs out of its cell
    per = doc.summary["energy"]["per_period"]
    assert cells[1, 3].get_text().get_text() == f"{per['air_in_mg']['total']:.2f}"


def test_report_names_software_outcome_gains_timeline_and_events_in_words(pdf, doc: RunDocument) -> None:
    text = "\n".join(_texts(pdf.summary_figure(doc, timeline(doc.events))))
    assert "PPAM Lab 0.1.0, git commit 0123456789ab" in text
    assert "Outcome: completed" in text
    assert re.search(r"0\.00 s\s+kp 400, kd 40, ki 0\s+\(configuration\)", text)
    assert re.search(r"1\.25 s\s+kp 300, kd 30, ki 0\s+\(changed\)", text)
    assert re.search(r"2\.75 s\s+kp 350, kd 35, ki 1\s+\(changed\)", text)
    assert re.search(r"~\s*2\.50 s\s+valve test by ana: muscle 1; signal inlet_a", text)
    assert "interlock trip: pressure_limit (muscle 1; p bar abs 4.6)" in text
    assert "{" not in text and "'reason'" not in text
    js = report_json(doc)
    assert js["software"]["git"] == "0123456789abcdef0123"
    assert [g["kp"] for g in js["gains"]] == [400.0, 300.0, 350.0]


@pytest.fixture(scope="module")
def figures(pdf, doc: RunDocument):
    import matplotlib.pyplot as plt

    figs = list(pdf.report_figures(doc))
    yield figs
    for fig in figs:
        plt.close(fig)


def test_every_pressure_says_bar_gauge_or_bar_abs(figures) -> None:
    texts = [t for fig in figures for t in _texts(fig)]
    pressure = [t for t in texts if re.search(r"\bbar\b", t)]
    assert any("bar gauge" in t for t in pressure)
    bare = [t for t in pressure if re.search(r"\bbar\b(?! gauge| abs)", t)]
    assert not bare, bare


def test_figures_mark_the_runs_events_on_their_time_axes(figures) -> None:
    angle, pressure = figures[1], figures[2]
    for fig in (angle, pressure):
        xs = {round(float(line.get_xdata()[0]), 3) for ax in fig.axes for line in ax.get_lines()
              if line.get_linestyle() == "-." and len(line.get_xdata()) == 2}
        assert {1.25, 2.5, 2.75, 2.9} <= xs
    titles = " ".join(ax.get_title("left") for ax in pressure.axes)
    assert "Figures 4.6, 4.7" in titles and "last two periods" in titles


def test_energy_rows_follow_table_4_2(doc: RunDocument) -> None:
    rows = energy_rows(doc.summary)
    # Table 4.2's rows, in its order, each with that quantity's figures (no label on the wrong
    # row), then the air drawn in through the exhausts (known because the plant is simulated)
    quantities = ["air_in_mg", "air_out_mg", "exergy_in_j", "exergy_out_j", "valve_in_ms", "valve_out_ms",
                  "air_drawn_mg"]
    assert [r[0] for r in rows] == ["Airflow input (mg)", "Airflow output (mg)", "Exergy inlet (J)",
                                    "Exergy outlet (J)", "Inlet valve action (ms)", "Outlet valve action (ms)",
                                    "Air drawn in, exhaust (mg)"]
    per = doc.summary["energy"]["per_period"]
    for (_, m1, m2, total), q in zip(rows, quantities, strict=True):
        assert (m1, m2, total) == (per[q]["muscle1"], per[q]["muscle2"], per[q]["total"])
    assert len({r[3] for r in rows[:6]}) == 6  # six different figures: a real run, not a default
    rig_summary = {"energy": {"per_period": {q: v for q, v in per.items() if q != "air_drawn_mg"}}}
    assert [r[0] for r in energy_rows(rig_summary)] == [r[0] for r in rows[:6]]  # a rig run: no air-drawn row


def test_report_json_carries_config_and_summary(doc: RunDocument) -> None:
    js = report_json(doc)
    assert js["run"]["id"] == 7 and js["run"]["samples"] == doc.rows.shape[0]
    assert js["config"]["trajectory"]["frequency_hz"] == doc.config.trajectory.frequency_hz
    assert js["summary"]["energy"]["per_period"]["exergy_in_j"]["total"] > 0


def test_mat_loads_back_with_one_variable_per_channel(doc: RunDocument) -> None:
    mat = load_mat(mat_bytes(doc))
    for name in COLUMNS:
        np.testing.assert_array_equal(mat[name], doc.column(name))
    assert "frequency_hz = 2.0" in str(mat["config_toml"])
    assert mat["config"].trajectory.frequency_hz == doc.config.trajectory.frequency_hz
    assert mat["config"].controller.bangbang.f_mbar == doc.config.controller.bangbang.f_mbar
    assert mat["summary"].tracking.rms_error_deg == pytest.approx(doc.summary["tracking"]["rms_error_deg"])
    assert int(mat["run_id"]) == 7


def test_interrupted_run_gets_partial_summary_from_its_samples() -> None:
    cfg = with_updates(ExperimentConfig(), {"run": {"duration_s": 3.0}, "energy": {"start_s": 1.0}})
    result = simulate(cfg)
    cut = int(2.0 / cfg.controller.sample_time_s)
    partial = summary_of_recorded(cfg, result.records[:cut], result.accumulators[: cut + 1])
    assert partial is not None and partial["partial"]
    assert 0 < partial["energy"]["periods"] < result.energy.periods
    assert summary_of_recorded(cfg, result.records[:100], result.accumulators[:101]) is None


def test_user_text_with_dollar_signs_is_printed_literally_not_parsed_as_mathtext(pdf, doc: RunDocument) -> None:
    import matplotlib.pyplot as plt

    odd = "$\\foo{$"  # a disc name, an operator's name, a stored note: mathtext cannot parse it
    cfg = with_updates(doc.config, {"model": {"pendulum": {"discs": [{"name": odd, "mass_kg": 1.0}]}}})
    audit = {"id": 6, "t_s": None, "wall": "2024-01-01T00:00:01.000", "kind": "audit",
             "detail": {"action": "reset", "who": odd}}
    odd_doc = replace(doc, config=cfg, events=[*doc.events, audit], config_problems=[f"discs: {odd} no longer taken"])

    figs = list(pdf.report_figures(odd_doc))
    try:
        texts = [t for fig in figs for t in _texts(fig)]
        assert any(f"reset by {odd}" in t for t in texts)
        assert any(f"NOTE: discs: {odd}" in t for t in texts)
        assert any('name = "$\\\\foo{$"' in t for t in texts)  # config_toml escapes the backslash
        pdf_bytes = pdf.pages_pdf(figs, odd_doc.id)  # report_pdf's rendering: mathtext would fail here
        assert pdf_bytes.startswith(b"%PDF") and pdf_bytes.rstrip().endswith(b"%%EOF")
    finally:
        for fig in figs:
            plt.close(fig)
