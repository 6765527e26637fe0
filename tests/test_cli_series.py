"""`ppam series` as a student runs it (docs/series.md): bad input is exit 2 with nothing started;
Ctrl-C ends the current run and the series `stopped`; `--resume` completes it, its `--json`
document and its `--out` result files."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

TRUTH = Path(__file__).parent / "data" / "series_truth.toml"
SHORT = ["--set", "run.duration_s=1.5", "--set", "energy.start_s=0.5", "--set", "trajectory.frequency_hz=1.75",
         "--set", "series.rest_s=0.6", "--set", "series.settle_deg=180"]


def ppam_series(*args: str, data: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "server.cli.launch", "series", "--data", str(data), *args],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(("args", "named"), [
    (["--grid", "controller.ps_nm=10:99:10"], "controller.ps_nm = 70.0: Input should be less than or equal to 60 "
                                              "(allowed range [1, 60])"),
    (["--grid", "controller.ps_nm=10:30"], "a range needs a STEP"),
    (["--grid", "nosuch.key=1,2"], "unknown key 'nosuch.key'"),
    (["--tune", "controller.ps_nm=30:10"], "lo < hi"),
    (["--set", "series.rest_x=1", "--grid", "controller.ps_nm=10"], "series.rest_x"),
    ([], "needs --grid"),
])
def test_bad_input_is_exit_2_naming_the_key_and_nothing_starts(tmp_path: Path, args: list[str], named: str) -> None:
    proc = ppam_series(*args, data=tmp_path / "data")
    assert proc.returncode == 2, proc.stderr
    assert named in proc.stderr
    assert not (tmp_path / "data" / "runs.sqlite").exists()  # the rig was never loaded


def counted_runs(data: Path) -> int:
    db = data / "runs.sqlite"
    if not db.exists():
        return 0
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=10) as con:
        try:
            return con.execute("SELECT COUNT(*) FROM series_runs WHERE counted = 1").fetchone()[0]
        except sqlite3.OperationalError:  # the tables are being created
            return 0


def test_ctrl_c_stops_the_series_resumably_and_resume_completes_it_with_its_result(tmp_path: Path) -> None:
    data, out = tmp_path / "data", tmp_path / "result"
    proc = subprocess.Popen([sys.executable, "-m", "server.cli.launch", "series", "--data", str(data), "--truth", str(TRUTH),
                             "--grid", "controller.ps_nm=16,24,32", *SHORT, "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while counted_runs(data) < 1:
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() is not None else ""
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr
    stopped = json.loads(stdout)
    assert stopped["status"] == "stopped" and stopped["resumable"] and stopped["cause"]["reason"] == "stopped"
    assert 1 <= stopped["n_runs"] < 3

    resumed = ppam_series("--resume", str(stopped["series_id"]), "--truth", str(TRUTH), "--json", "--out", str(out),
                          data=data)
    assert resumed.returncode == 0, resumed.stderr
    doc = json.loads(resumed.stdout)
    assert set(doc) >= {"series_id", "status", "kind", "objective", "runs", "optimum", "n_runs"}
    assert doc["status"] == "done" and doc["kind"] == "grid" and doc["objective"] == "exergy_in_j"
    counted = [r for r in doc["runs"] if r["counted"]]
    assert sorted(r["index"] for r in counted) == [0, 1, 2]
    assert [r["values"]["controller.ps_nm"] for r in sorted(counted, key=lambda r: r["index"])] == [16, 24, 32]
    assert all(set(r) >= {"run_id", "values", "objective", "tracking_rms_deg"} for r in doc["runs"])
    best = min(counted, key=lambda r: r["objective"])
    assert doc["optimum"]["values"] == {"controller.ps_nm": best["values"]["controller.ps_nm"]}
    assert doc["optimum"]["uncertainty"]["controller.ps_nm"] == 4.0  # half the grid step
    for name in ("result.json", "result.csv", "result.md", "result.png"):
        assert (out / name).stat().st_size > 0
    result = json.loads((out / "result.json").read_text())
    assert result["curves"][0]["offline"]["nominal"] and result["curves"][0]["ps_calculated_nm"] > 0
