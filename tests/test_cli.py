"""The `ppam` CLI as a user runs it: a real subprocess."""

import csv
import json
import os
import subprocess
import sys
import tomllib

import pytest

PPAM = [sys.executable, "-m", "server.cli.launch"]
QUANTITIES = ("air_in_mg", "air_out_mg", "exergy_in_j", "exergy_out_j", "valve_in_ms", "valve_out_ms")


def run(*args):
    return subprocess.run([*PPAM, *args], capture_output=True, text=True, timeout=120)


def test_simulate_json_has_the_design_keys():
    proc = run("simulate", "--json", "--set", "run.duration_s=3")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["energy"]["periods"] == pytest.approx(2.0)
    for q in QUANTITIES:
        assert set(doc["energy"]["per_period"][q]) >= {"muscle1", "muscle2", "total"}
    assert set(doc["tracking"]) >= {"rms_error_deg", "max_error_deg"}
    assert doc["ps"]["mean_nm"] == pytest.approx(20.0)
    # SPEC §5: air drawn in through an exhaust, on its own beside the Table 4.2 quantities
    drawn = doc["energy"]["per_period"]["air_drawn_mg"]
    assert drawn["total"] == pytest.approx(drawn["muscle1"] + drawn["muscle2"]) and drawn["total"] >= 0.0


def test_simulate_prints_a_readable_energy_table():
    proc = run("simulate", "--set", "run.duration_s=3")
    assert proc.returncode == 0
    assert "Exergy inlet (J)" in proc.stdout and "Muscle 1" in proc.stdout


def test_simulate_out_writes_csv_and_resolved_config(tmp_path):
    proc = run("simulate", "--out", str(tmp_path), "--set", "run.duration_s=1", "--set", "energy.start_s=0.5")
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "data.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:2] == ["t_s [s]", "theta_rad [rad]"]
    assert len(rows) == 1 + 500
    config = tomllib.loads((tmp_path / "config.toml").read_text())
    assert config["run"]["duration_s"] == 1.0 and config["controller"]["kp"] == 400.0


def test_stiffness_json():
    proc = run("stiffness", "--json", "--set", "trajectory.frequency_hz=1.5")
    assert json.loads(proc.stdout)["ps_nm"] == pytest.approx(14.0, rel=0.02)


def test_bad_value_exits_2_naming_the_key_and_range_and_prints_nothing_on_stdout():
    proc = run("simulate", "--json", "--set", "controller.sample_time_s=0.5")
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert "controller.sample_time_s" in proc.stderr and "[0.001, 0.01]" in proc.stderr


def test_config_file(tmp_path):
    path = tmp_path / "exp.toml"
    path.write_text("[trajectory]\nfrequency_hz = 1.75\n")
    proc = run("stiffness", "--json", "--config", str(path))
    assert json.loads(proc.stdout)["ps_nm"] == pytest.approx(23.7, rel=0.02)


@pytest.mark.parametrize("name, content", [
    ("arrays.toml", ("a = " + "[" * 5000 + "]" * 5000 + "\n").encode()),  # the parser runs out of stack
    ("tables.toml", ("a = " + "{b = " * 5000 + "1" + "}" * 5000 + "\n").encode()),
    ("latin1.toml", '[run]\n# durée\nduration_s = 1.0\n'.encode("latin-1")),
])
def test_a_config_file_that_cannot_be_read_exits_2_naming_the_file_not_a_traceback(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    proc = run("simulate", "--config", str(path))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--config {path}: not " in lines[0], proc.stderr


def test_a_truth_file_nested_5000_deep_exits_2_naming_the_file_not_a_traceback(tmp_path):
    path = tmp_path / "truth.toml"
    path.write_text("[model.pendulum]\nm1_kg = " + "[" * 5000 + "]" * 5000 + "\n")
    proc = run("run", "--data", str(tmp_path / "data"), "--truth", str(path))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert f"--truth {path}: not valid TOML: nested too deeply" in proc.stderr


def test_a_set_value_nested_5000_deep_exits_2_naming_its_key_not_a_traceback():
    proc = run("simulate", "--set", "model.pendulum.m1_kg=" + "[" * 5000 + "]" * 5000)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stderr.startswith("ppam: configuration error: model.pendulum.m1_kg = '[[[")


def test_bangbang_table_4_4_is_set_by_name_from_the_command_line(tmp_path):
    proc = run("simulate", "--set", "controller.bangbang.table=4.4", "--set", "run.duration_s=1",
               "--set", "energy.start_s=0", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    resolved = tomllib.loads((tmp_path / "config.toml").read_text())
    assert resolved["controller"]["bangbang"]["table"] == "4.4"


def test_a_bad_environment_value_is_one_line_and_exit_status_2_not_a_traceback(tmp_path):
    env = {"PATH": "/usr/bin:/bin", "PPAM_TOKEN": "short"}
    proc = subprocess.run([*PPAM, "serve", "--data", str(tmp_path)], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "PPAM_TOKEN" in lines[0] and "16" in lines[0], proc.stderr



# the console script's main, on a command that loads numpy, then scipy's BLAS
_BLAS_THREADS = ("import os; from server.cli.launch import main; main(['stiffness', '--json']); import scipy.linalg; "
                 "print(os.environ['OPENBLAS_NUM_THREADS'], len(os.listdir('/proc/self/task')))")


def _blas_process(user_value: str | None) -> tuple[str, int]:
    """(OPENBLAS_NUM_THREADS, threads) of a process that loads `ppam`, numpy and scipy's BLAS."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if user_value is not None:
        env["OPENBLAS_NUM_THREADS"] = user_value
    out = subprocess.run([sys.executable, "-c", _BLAS_THREADS], capture_output=True, text=True, env=env, check=True)
    value, threads = out.stdout.splitlines()[-1].split()
    return value, int(threads)


def test_ppam_processes_run_blas_on_one_thread():
    # without it OpenBLAS starts a thread per further core for numpy's and for scipy's BLAS, and
    # spins them after every call
    assert _blas_process(None) == ("1", 1)


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: OpenBLAS starts no thread whatever the setting")
def test_a_blas_thread_count_set_by_the_user_is_kept():
    value, threads = _blas_process("2")
    assert value == "2" and threads > 1
