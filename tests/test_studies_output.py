"""`ppam study NAME`: JSON on stdout, and JSON + Markdown + PNG figures in --out."""

from __future__ import annotations

import json

import pytest

from server.cli.main import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_study_sweep_json_has_the_design_shape_and_files_are_written(capsys, tmp_path):
    rc, out, err = run_cli(capsys, "study", "sweep", "--frequencies", "1.75,2", "--ps-range", "30:36:3",
                           "--workers", "2", "--json", "--out", str(tmp_path))
    assert rc == 0
    doc = json.loads(out)  # stdout holds exactly one JSON document
    assert [f["frequency_hz"] for f in doc["frequencies"]] == [1.75, 2.0]
    for entry in doc["frequencies"]:
        assert {"frequency_hz", "ps_calculated_nm", "ps_optimal_exergy_nm", "ps_optimal_valve_nm", "rows"} <= set(entry)
        assert [r["ps_nm"] for r in entry["rows"]] == [30.0, 33.0, 36.0]
    assert json.loads((tmp_path / "sweep.json").read_text()) == doc
    md = (tmp_path / "sweep.md").read_text()
    assert "| 2 | 34.9 | 31.7 |" in md  # ours beside the thesis's calculated p_s
    assert (tmp_path / "fig_4_8_sweep.png").read_bytes().startswith(PNG_MAGIC)
    assert "6/6" in err  # the progress bar went to stderr


@pytest.mark.parametrize("argv, files", [
    (["table-4.2"], ["fig_4_4_closed_muscles.png", "fig_4_5_angle_velocity.png", "fig_4_6_pressures_ps16.png",
                     "fig_4_7_pressures_ps32.png"]),
    (["chirp"], ["fig_4_9_chirp_constant_ps.png", "fig_4_10_stiffness_cot.png", "fig_4_11_chirp_online_ps.png",
                 "fig_4_12_chirp_constant_ps.png", "fig_4_13_ps_vs_frequency.png", "fig_4_14_ps_error.png"]),
    (["robustness"], ["fig_4_1_angle.png", "fig_4_2_torques.png", "fig_4_3_muscle1_pressure.png"]),
    (["free-oscillation", "--ps-values", "19,30"], ["fig_4_21_free_oscillation.png",
                                                    "fig_free_oscillation_frequency.png"]),
])
def test_every_study_writes_its_json_markdown_and_thesis_figures(capsys, tmp_path, argv, files):
    name = argv[0]
    rc, out, _ = run_cli(capsys, "study", *argv, "--workers", "1", "--out", str(tmp_path))
    assert rc == 0
    assert out.startswith("### ")  # the Markdown comparison is printed without --json
    doc = json.loads((tmp_path / f"{name}.json").read_text())
    assert doc["cases"]
    assert (tmp_path / f"{name}.md").read_text().strip() in out
    for f in files:
        assert (tmp_path / f).read_bytes().startswith(PNG_MAGIC), f


def test_table_4_2_markdown_puts_the_thesis_beside_ours(capsys, tmp_path):
    rc, out, _ = run_cli(capsys, "study", "table-4.2", "--workers", "1")
    assert rc == 0
    assert "228.0" in out and "276.2" in out  # the thesis's totals at p_s = 16 Nm
    assert "Exergy inlet (J)" in out


@pytest.mark.parametrize("bad", [["--ps-range", "6:5:1"], ["--ps-range", "6:52"], ["--frequencies", "2,x"]])
def test_study_refuses_malformed_sweep_flags(capsys, bad):
    with pytest.raises(SystemExit) as exc:
        main(["study", "sweep", *bad])
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


def test_study_reports_a_config_error_by_key(capsys):
    rc, out, err = run_cli(capsys, "study", "sweep", "--frequencies", "9", "--ps-range", "30:30:1", "--workers", "1")
    assert rc == 2
    assert "trajectory.frequency_hz" in err and out == ""


def test_the_sweep_figure_keeps_every_text_inside_the_image_with_five_digit_values(tmp_path, monkeypatch):
    # The sweep's figure is placed by hand (figures.SWEEP_MARGINS), not measured: a label that the
    # margins cut would be lost from the PNG without an error.
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from ppam_core.studies.sweep import FrequencySweep, SweepResult, SweepRow
    from server.studies import figures as sf

    drawn = []
    save = sf._save
    monkeypatch.setattr(sf, "_save", lambda fig, path, **kw: (drawn.append(fig), save(fig, path, **kw))[1])
    rows = [SweepRow(ps_nm=ps, air_in_mg=1.0, air_out_mg=1.0, exergy_in_j=-12345.0 + 900.0 * ps, exergy_out_j=1.0,
                     valve_in_ms=1.0, valve_out_ms=1.0, valve_total_ms=99999.0 - 50.0 * ps, rms_error_deg=0.1,
                     pressure_clamped_fraction=0.2 if ps > 40 else 0.0) for ps in range(6, 53)]
    freqs = [FrequencySweep(f, 20.0, 12.0, 12.0, (10.0, 14.0), rows) for f in (1.5, 1.75, 2.0, 2.25)]
    sf.sweep_figure(SweepResult(freqs, 3.0), tmp_path / "sweep.png")
    fig = drawn[0]
    fig.set_dpi(sf.DPI)  # as saved
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    # everything drawn (axes with their tick and axis labels, titles, legends), in inches
    tight = fig.get_tightbbox(canvas.get_renderer())
    width_in, height_in = fig.get_size_inches()
    assert tight.x0 >= 0.0 and tight.y0 >= 0.0, tight
    assert tight.x1 <= width_in and tight.y1 <= height_in, tight
    assert tight.width > 0.9 * width_in  # the axes fill the image: the check measured the plot
