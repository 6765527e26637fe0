"""Model identification from recorded runs: recover a hidden truth, flag what the
data cannot separate, refuse bad input by name.

The records come from the plant running a hidden truth under the nominal controller, seen through
non-ideal sensors (4096-count encoder, filtered velocity in the controller, 3 mbar noise and a
12-bit converter on the pressures; tests/truth_records.py). The expected values are the truth's, set by hand there.
"""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from truth_records import ENCODER_RAD, TRUTH, as_record, measured_rows

from ppam_core.config import load_config
from ppam_core.identification.fit import identify
from ppam_core.identification.menu import parse_keys, with_values
from ppam_core.simulate import COL, COLUMNS
from server.cli.main import main
from server.runs.export import csv_text
from server.runs.storage import RunStore

TRACKING = ["run.duration_s=2", "energy.start_s=0.5", "sensors.ideal=false"]


@pytest.fixture(scope="module")
def tracking():
    cfg, rows = measured_rows(TRACKING, TRUTH)
    return cfg, as_record("tracking", cfg, rows)


def _within(est, truth: float, rel: float) -> None:
    assert abs(est.value - truth) <= rel * abs(truth), (est.key, est.value, truth)
    assert abs(est.value - truth) <= 3.0 * est.stderr, (est.key, est.value, est.stderr, truth)


def test_identify_recovers_mass_friction_exponent_and_a_weak_valve_of_a_hidden_truth(tracking):
    cfg, rec = tracking
    base = with_values(cfg, {"model.pneumatics.dead_volume_ml": 12.0})  # measured apart (see the next test)
    keys = "model.pendulum.m1_kg,model.pendulum.friction_nms,model.pneumatics.polytropic_n,model.pneumatics.valve_c_scale[2]"
    result = identify([rec], parse_keys(keys), base)
    est = {p.key: p for p in result.parameters}
    assert all(p.identifiable for p in result.parameters), result.warnings
    _within(est["model.pendulum.m1_kg"], TRUTH["model.pendulum.m1_kg"], 0.02)
    _within(est["model.pneumatics.polytropic_n"], TRUTH["model.pneumatics.polytropic_n"], 0.03)
    _within(est["model.pendulum.friction_nms"], TRUTH["model.pendulum.friction_nms"], 0.20)
    _within(est["model.pneumatics.valve_c_scale[2]"], TRUTH["model.pneumatics.valve_c_scale[2]"], 0.05)
    # the fit explains the record down to the sensors: angle within ~2 encoder counts, pressures ~noise
    assert result.rms_after["theta_deg"] < 2 * math.degrees(ENCODER_RAD)
    assert result.rms_after["p1_bar"] < 0.006 < result.rms_before["p1_bar"]


def test_polytropic_exponent_and_dead_volume_from_tracking_alone_are_flagged_as_inseparable(tracking):
    # Closed or filling, a muscle's pressure moves with n / (V + V_dead): over a tracking run's
    # small volume swing only that combination shows (dP/P = -n dV / (V + V_dead), eq 2.13).
    cfg, rec = tracking
    others = {k: v for k, v in TRUTH.items() if k not in ("model.pneumatics.polytropic_n", "model.pneumatics.dead_volume_ml")}
    keys = "model.pneumatics.polytropic_n,model.pneumatics.dead_volume_ml"
    result = identify([rec], parse_keys(keys), with_values(cfg, others))
    assert not any(p.identifiable for p in result.parameters)
    assert all(p.stderr == math.inf for p in result.parameters)
    assert any("polytropic_n" in w and "dead_volume_ml" in w for w in result.warnings)


@pytest.fixture(scope="module")
def csv_file(tmp_path_factory, tracking):
    cfg, _ = tracking
    _, rows = measured_rows(TRACKING, TRUTH)
    path = tmp_path_factory.mktemp("ident") / "data.csv"
    path.write_text(csv_text(COLUMNS, rows))
    return path


def test_identify_cli_writes_an_identified_toml_that_config_accepts(capsys, tmp_path, csv_file):
    out = tmp_path / "out"
    rc = main(["identify", "--csv", str(csv_file), *(x for k in TRACKING for x in ("--set", k)),
               "--set", "model.pneumatics.polytropic_n=1.25", "--set", "model.pneumatics.dead_volume_ml=12",
               "--set", "model.pneumatics.valve_c_scale=[1,1,0.75,1,1,1,1,1]", "--set", "model.pendulum.friction_nms=0.08",
               "--params", "model.pendulum.m1_kg", "--workers", "1", "--json", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    doc = json.loads(captured.out)
    m1 = doc["parameters"]["model.pendulum.m1_kg"]
    assert set(m1) >= {"value", "stderr", "initial", "bounds"} and m1["initial"] == 5.327
    assert set(doc["residual_rms"]) == {"before", "after"} and isinstance(doc["wall_s"], float)
    identified = load_config((out / "identified.toml").read_text())
    assert abs(identified.model.pendulum.m1_kg - TRUTH["model.pendulum.m1_kg"]) < 0.02 * TRUTH["model.pendulum.m1_kg"]
    assert identified.model.pneumatics.polytropic_n == 1.25  # the nominal model it was fitted in
    assert {p.name for p in out.iterdir()} >= {"identification.json", "identification.md", "replay_1.png",
                                               "residuals_1.png"}


@pytest.fixture(scope="module")
def short_and_partial_csvs(tmp_path_factory, tracking):
    _, rec = tracking
    d = tmp_path_factory.mktemp("bad")
    cfg, rows = measured_rows(["run.duration_s=0.4", "energy.start_s=0.1"], TRUTH)
    (d / "short.csv").write_text(csv_text(COLUMNS, rows))
    keep = [c for c in COLUMNS if c != "p2_bar"]
    full = np.column_stack([rec.t_s, rec.theta_rad, rec.p1_bar, rec.signals])
    names = ["t_s", "theta_rad", "p1_bar", *COLUMNS[COL["m1_inlet_a"]:]]
    assert set(names) <= set(keep)
    (d / "no_p2.csv").write_text(csv_text(names, full))
    return d


@pytest.mark.parametrize("args, named", [
    (["--params", "model.pendulum.mass_kg"], "unknown key"),
    (["--params", "model.pendulum.l1_m"], "not one ppam identify can estimate"),
    (["--params", "model.pendulum.m1_kg", "--bounds", "model.pendulum.m1_kg=6:8"], "exclude the nominal value 5.327"),
    (["--params", "model.pendulum.m1_kg", "--csv-name", "no_p2.csv"], "p2_bar"),
    (["--params", "model.pendulum.m1_kg", "--csv-name", "short.csv"], "too short"),
])
def test_identify_refuses_bad_input_by_name_with_exit_2(capsys, csv_file, short_and_partial_csvs, args, named):
    if "--csv-name" in args:
        i = args.index("--csv-name")
        args = args[:i] + ["--csv", str(short_and_partial_csvs / args[i + 1])] + args[i + 2:]
    else:
        args = args + ["--csv", str(csv_file)]
    rc = main(["identify", "--workers", "1", *args])
    err = capsys.readouterr().err
    assert rc == 2 and named in err, err


def test_identify_from_a_run_recorded_on_the_truth_rig(tmp_path):
    """The whole path: `ppam run --truth` records on the simulated rig (the run keeps the nominal
    model and only the truth's sha256), `ppam identify --run` reads it."""
    truth = tmp_path / "truth.toml"
    text = f"[model.pendulum]\nm1_kg = {TRUTH['model.pendulum.m1_kg']}\n"
    truth.write_text(text)
    data = tmp_path / "data"
    ppam = [sys.executable, "-m", "server.cli.launch"]
    run = subprocess.run([*ppam, "run", "--truth", str(truth), "--data", str(data), "--set", "run.duration_s=1.5",
                          "--set", "energy.start_s=0.5", "--set", "sensors.ideal=false", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    run_id = json.loads(run.stdout)["run_id"]
    stored = RunStore.in_dir(data, readonly=True).get_run(run_id)
    assert stored.versions["sim_truth_sha256"] == hashlib.sha256(text.encode()).hexdigest()
    assert stored.config["model"]["pendulum"]["m1_kg"] == 5.327
    done = subprocess.run([*ppam, "identify", "--run", str(run_id), "--data", str(data), "--params",
                           "model.pendulum.m1_kg", "--workers", "1", "--json"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    m1 = json.loads(done.stdout)["parameters"]["model.pendulum.m1_kg"]
    assert abs(m1["value"] - TRUTH["model.pendulum.m1_kg"]) < 0.02 * TRUTH["model.pendulum.m1_kg"]
    assert abs(m1["value"] - TRUTH["model.pendulum.m1_kg"]) < 3 * m1["stderr"]


def test_identification_figures_print_a_record_name_with_dollar_signs_as_typed(tmp_path, tracking):
    from server.studies.identification_output import figures

    _, rec = tracking
    odd = replace(rec, name="/data/$\\foo{$/data.csv")  # a CSV's path: mathtext cannot parse it
    replayed = np.zeros((rec.t_s.size, 3))
    result = SimpleNamespace(simulated_before=[replayed], simulated_after=[replayed])
    paths = figures([odd], result, tmp_path)
    assert [p.name for p in paths] == ["replay_1.png", "residuals_1.png"]
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in paths)
