"""`ppam run`, `ppam valve-test`, `ppam leak-test`, `ppam calibrate` with the JSON of DESIGN.md."""

import json
import subprocess
import sys

from server.runs.storage import RunStore


def ppam(*args, data):
    proc = subprocess.run([sys.executable, "-m", "server.cli.launch", *args, "--data", str(data), "--json"],
                          capture_output=True, text=True, timeout=120)
    return proc.returncode, proc.stdout, proc.stderr


def test_ppam_run_prints_the_simulate_keys_loop_and_run_id(tmp_path):
    rc, out, err = ppam("run", "--set", "run.duration_s=1.5", "--set", "energy.start_s=0.5", data=tmp_path)
    assert rc == 0, (out, err, [(e.kind, e.detail) for e in RunStore.in_dir(tmp_path, readonly=True).events(1)])
    doc = json.loads(out)
    assert {"energy", "tracking", "ps", "loop", "run_id"} <= set(doc)
    assert set(doc["energy"]["per_period"]) == {"air_in_mg", "air_out_mg", "exergy_in_j", "exergy_out_j",
                                                 "valve_in_ms", "valve_out_ms"}
    assert {"period_s", "ticks", "missed", "jitter_p99_s", "jitter_max_s"} <= set(doc["loop"])
    assert doc["loop"]["ticks"] == 750
    assert doc["loop"]["kernel_calls_per_tick"] == 2 and 0 < doc["loop"]["compute_p50_s"] <= doc["loop"]["compute_p99_s"]
    assert RunStore.in_dir(tmp_path, readonly=True).get_run(doc["run_id"]).status == "done"


def test_ppam_run_refuses_a_pressure_clamp_an_offline_study_may_use(tmp_path):
    rc, out, err = ppam("run", "--set", "controller.pressure_max_bar=3.5", data=tmp_path)
    assert rc == 2 and out == ""
    assert "controller.pressure_max_bar = 3.5" in err and "at most 3 bar gauge" in err
    assert RunStore.in_dir(tmp_path, readonly=True).list_runs() == []


def test_ppam_valve_test_reports_slopes_and_verdict(tmp_path):
    rc, out, err = ppam("valve-test", "--muscle", "1", "--signal", "exhaust_a", data=tmp_path)
    doc = json.loads(out)
    assert rc == 0 and doc["pass"] is True, err
    assert doc["pressure_slope_bar_s"] < 0 and doc["expected_slope_bar_s"] < 0
    c = doc["conductance"]  # the nominal rig: valve_c 25 x valve_c_scale[2] 1
    assert abs(c["c_std_l_min_bar"] - 25.0) <= 0.05 * 25.0 and c["verdict"] == "within tolerance", c
    assert RunStore.in_dir(tmp_path, readonly=True).get_run(doc["run_id"]).summary["kind"] == "valve_test"


def test_ppam_leak_test_reports_the_pressure_slope_and_verdict(tmp_path):
    rc, out, err = ppam("leak-test", "--muscle", "1", "--hold-s", "0.5", data=tmp_path)
    assert rc == 0, err
    doc = json.loads(out)
    assert {"pressure_slope_bar_s", "pass"} <= set(doc) and doc["muscle"] == 1 and doc["pass"] is True
    assert abs(doc["pressure_slope_bar_s"]) < doc["tolerance_bar_s"]  # a tight closed muscle (sim rig)
    assert "samples" not in doc
    rc, out, err = ppam("leak-test", "--muscle", "3", data=tmp_path)
    assert rc == 2 and "--muscle" in err and out == ""


def test_ppam_calibrate_writes_the_fit_and_residuals(tmp_path):
    rc, out, err = ppam("calibrate", "--pressures", "1,2,3", "--samples", "20", data=tmp_path)
    assert rc == 0, err
    doc = json.loads(out)
    assert (tmp_path / "calibration.json").exists()
    assert len(doc["channels"]["muscle1"]["residuals_bar"]) == 3


def test_nidaq_backend_without_driver_is_a_clear_error(tmp_path):
    rc, out, err = ppam("run", "--backend", "nidaq", data=tmp_path)
    assert rc == 2 and out == ""
    assert "the nidaq backend needs NI-DAQmx" in err and len(err.strip().splitlines()) == 1  # one line
