"""Energy report PDF/JSON and MAT export of a run, from a real simulation."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest
import scipy.io

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.records import COLUMNS
from ppam_core.simulate import simulate
from server.runs.document import RunDocument, summary_of_recorded
from server.runs.mat_export import mat_bytes
from server.runs.report import energy_rows, report_json, report_pdf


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
        events=[{"id": 1, "t_s": 0.0, "wall": "x", "kind": "operator", "detail": {"action": "start"}}],
    )


def test_pdf_is_a_multi_page_pdf(doc: RunDocument) -> None:
    pdf = report_pdf(doc)
    assert pdf.startswith(b"%PDF")
    # summary, tracking, pressures, p_s/torque, loop timing, configuration
    assert len(re.findall(rb"/Type\s*/Page\b", pdf)) == 6


def test_energy_rows_follow_table_4_2(doc: RunDocument) -> None:
    rows = energy_rows(doc.summary)
    assert [r[0] for r in rows][:2] == ["Airflow input (mg)", "Airflow output (mg)"]
    for _, m1, m2, total in rows:
        assert total == pytest.approx(m1 + m2)


def test_report_json_carries_config_and_summary(doc: RunDocument) -> None:
    js = report_json(doc)
    assert js["run"]["id"] == 7 and js["run"]["samples"] == doc.rows.shape[0]
    assert js["config"]["trajectory"]["frequency_hz"] == doc.config.trajectory.frequency_hz
    assert js["summary"]["energy"]["per_period"]["exergy_in_j"]["total"] > 0


def test_mat_loads_back_with_one_variable_per_channel(doc: RunDocument) -> None:
    mat = scipy.io.loadmat(io.BytesIO(mat_bytes(doc)), squeeze_me=True, struct_as_record=False)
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
