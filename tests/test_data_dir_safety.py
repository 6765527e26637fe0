"""Safety and durability of one data directory under real use, through the real
`ppam serve` (web process + rig process, simulated rig, SQLite on disk) and the real
`ppam` commands as subprocesses:

- one owner per data directory (and per NI device): a second `ppam serve|run|valve-test|calibrate`
  exits 2 naming the holder's pid;
- a mid-run gain change is a `set_gains` event with its run time and shows in the CSV/MAT kp/kd/ki
  columns; `POST /api/reset` during a run is 409; a stopped run says `ended_by: stopped`;
- every rewrite of config.toml keeps the previous one as config.toml.bak, and a bad config.toml
  stops `ppam serve` from starting (exit 2, naming the file, the key and the range);
- SIGTERM of `ppam serve` mid-run ends the run `aborted` with a `shutdown` event, safe valves,
  and no leaked semaphores.

Figures are printed (`pytest -s tests/test_data_dir_safety.py | grep FIGURE`) and recorded in
docs/reliability.md ("Data directory and service life").
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import httpx
import numpy as np
import pytest
from mat_reader import load_mat
from serve_process import AUTH, TOKEN, Served, start_serve, stop_serve, wait_status

from hardware.owner_lock import device_lock
from ppam_core.records import COL
from ppam_core.signals import SAFE_SIGNALS
from server.datadir import claim_data_dir
from server.runs.storage import RunStore

PPAM = Path(sys.executable).with_name("ppam")
SIG = slice(COL["m1_inlet_a"], COL["m1_inlet_a"] + 8)
SHORT_RUN = {"run": {"duration_s": 1.0}, "energy": {"start_s": 0.5}}


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Served:
    """The module's own `ppam serve` on one data directory (the last test stops it)."""
    s = start_serve(tmp_path_factory.mktemp("datadir") / "data")
    yield s
    stop_serve(s)


@pytest.fixture()
def op(served: Served) -> httpx.Client:
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as c:
        assert c.post("/api/lease", json={"force": True}).status_code == 200
        yield c


def ppam(*args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([str(PPAM), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PPAM_TOKEN": TOKEN, **(env or {})})


def test_a_second_owner_of_the_data_directory_or_the_ni_device_exits_2_naming_the_holder(
        served: Served, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = str(served.data_dir)
    web_pid = served.proc.pid
    lock_dir = tmp_path / "locks"
    monkeypatch.setenv("PPAM_LOCK_DIR", str(lock_dir))
    held = device_lock("Dev1").acquire()  # this test process holds the NI device Dev1 ...
    try:
        procs = {
            "serve": ppam("serve", "--port", "0", "--data", d),
            "run": ppam("run", "--data", d, "--set", "run.duration_s=0.5", "--set", "energy.start_s=0.1"),
            "valve-test": ppam("valve-test", "--muscle", "1", "--signal", "inlet_a", "--data", d),
            "calibrate": ppam("calibrate", "--pressures", "1.5,2.5", "--data", d),
            # ... so a rig on another data directory cannot open it
            "nidaq": ppam("run", "--backend", "nidaq", "--data", str(tmp_path / "other")),
        }
        results = {name: (p.wait(120), p.communicate()[1]) for name, p in procs.items()}
    finally:
        held.release()
    for name in ("serve", "run", "valve-test", "calibrate"):
        rc, err = results[name]
        assert rc == 2 and f"data directory {d} is in use by process {web_pid}" in err, (name, rc, err)
    rc, err = results["nidaq"]
    assert rc == 2 and f"NI device Dev1 is in use by process {os.getpid()}" in err, (rc, err)
    assert not (tmp_path / "other" / "runs.sqlite").exists()
    # the service itself carried on
    assert httpx.get(served.url + "/api/health").json()["controller"]["state"] in ("idle", "tripped")


def test_a_public_port_in_use_exits_2_naming_it_before_anything_starts(tmp_path: Path) -> None:
    """uvicorn's own bind came after the rig process had started and the banner had printed a URL
    that never answered, and exited 3 with its traceback-like log line."""
    d = tmp_path / "data"
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        p = ppam("serve", "--port", str(port), "--data", str(d))
        out, err = p.communicate(timeout=120)
    assert p.returncode == 2, (p.returncode, out, err)
    assert err.strip() == f"ppam: cannot listen on 127.0.0.1:{port} (Address already in use): pass --port N"
    assert out == "" and not (d / "runs.sqlite").exists()  # no banner, no rig process, no store
    claim_data_dir(d).release()  # and the directory is free again


def test_a_mid_run_gain_change_is_a_timed_event_and_in_the_exports_and_reset_during_a_run_is_409(
        op: httpx.Client) -> None:
    op.post("/api/reset")
    kp0 = op.get("/api/config").json()["controller"]["kp"]
    run_id = op.post("/api/runs", json={"run": {"duration_s": 3.0}, "energy": {"start_s": 0.5}}).json()["id"]
    wait_status(op, run_id, ("running",))
    while op.get(f"/api/runs/{run_id}").json()["samples"] < 100:  # the loop is ticking (0.2 s in)
        time.sleep(0.05)
    gains = op.post("/api/gains", json={"kp": kp0 + 200.0, "kd": 45.0, "ki": 1.0})
    assert gains.status_code == 200 and gains.json()["applied_to_run"] is True
    reset = op.post("/api/reset")
    assert reset.status_code == 409 and f"run {run_id} is active" in reset.json()["detail"]
    assert op.post(f"/api/runs/{run_id}/stop").status_code == 200
    stopped = wait_status(op, run_id, ("done", "aborted", "failed"))
    assert stopped["status"] == "done" and stopped["ended_by"] == "stopped"
    assert stopped["stop"]["samples"] == stopped["samples"]

    (change,) = [e for e in stopped["events"] if e["kind"] == "set_gains"]
    t_change = change["t_s"]
    assert 0.0 < t_change < stopped["samples"] * 0.002
    assert change["detail"] == {"kp": kp0 + 200.0, "kd": 45.0, "ki": 1.0, "tick": round(t_change / 0.002)}

    lines = op.get(f"/api/runs/{run_id}/data.csv").text.strip().splitlines()
    header = lines[0].split(",")
    assert header[-3:] == ["kp [1/s^2]", "kd [1/s]", "ki [1/s^3]"]
    table = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    t, kp, kd, ki = table[:, 0], table[:, -3], table[:, -2], table[:, -1]
    before, after = t < t_change - 1e-9, t >= t_change - 1e-9
    assert before.sum() > 0 and after.sum() > 0
    assert np.all(kp[before] == kp0) and np.all(kp[after] == kp0 + 200.0)
    assert np.all(kd[after] == 45.0) and np.all(ki[after] == 1.0)
    mat = load_mat(op.get(f"/api/runs/{run_id}/data.mat").content)
    assert np.array_equal(mat["kp"], kp) and mat["gains"].shape == (2, 4)
    assert mat["gains"][1].tolist() == [t_change, kp0 + 200.0, 45.0, 1.0]

    done = wait_status(op, op.post("/api/runs", json=SHORT_RUN).json()["id"], ("done", "aborted", "failed"))
    assert done["status"] == "done" and done["ended_by"] == "completed"
    print(f"FIGURE gains: change at t_s = {t_change:.3f} s; stopped run ended_by={stopped['ended_by']} "
          f"({stopped['samples']} samples), the next ended_by={done['ended_by']}")


def test_config_rewrites_keep_a_backup_and_a_bad_config_toml_refuses_to_start(
        op: httpx.Client, served: Served, tmp_path: Path) -> None:
    path = served.data_dir / "config.toml"
    assert op.patch("/api/config", json={"controller": {"pressure_max_bar": 2.5}}).status_code == 200
    first = path.read_text()
    assert op.patch("/api/config", json={"controller": {"pressure_max_bar": 2.4}}).status_code == 200
    assert (served.data_dir / "config.toml.bak").read_text() == first
    assert tomllib.loads(path.read_text())["controller"]["pressure_max_bar"] == 2.4
    assert not (served.data_dir / "config.toml.tmp").exists()

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.toml").write_text(path.read_text().replace("pressure_max_bar = 2.4", "pressure_max_bar = 30"))
    p = ppam("serve", "--port", "0", "--data", str(bad))
    rc, err = p.wait(120), p.communicate()[1]
    assert rc == 2, err
    assert f"{bad / 'config.toml'}: controller.pressure_max_bar = 30" in err and "allowed range [0.5, 3.5]" in err
    assert "pressure_max_bar = 30" in (bad / "config.toml").read_text()  # the operator's file is untouched
    assert not (bad / "runs.sqlite").exists()  # refused before any controller started


def test_a_config_toml_nested_5000_deep_refuses_to_start_ppam_serve_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "deep"
    bad.mkdir()
    (bad / "config.toml").write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    p = ppam("serve", "--port", "0", "--data", str(bad))
    err = p.communicate(timeout=120)[1]  # not wait(): a traceback this deep would fill the pipe
    assert p.returncode == 2 and "Traceback" not in err, err[-3000:]
    assert f"{bad / 'config.toml'}: not valid TOML: nested too deeply" in err
    assert not (bad / "runs.sqlite").exists()


def runs_in(d: Path) -> list:
    if not (d / "runs.sqlite").exists():
        return []
    store = RunStore.in_dir(d, readonly=True)
    try:
        return store.list_runs()
    finally:
        store.close()


CLAIM = """import sys
from server.datadir import StartRefused, claim_data_dir
try:
    claim_data_dir(sys.argv[1])
except StartRefused as exc:
    sys.exit(str(exc))
"""


def test_deleting_ppam_lock_does_not_let_another_process_claim_the_data_directory(tmp_path: Path) -> None:
    d = tmp_path / "data"
    held = claim_data_dir(d)
    try:
        (d / "ppam.lock").unlink()
        other = subprocess.run([sys.executable, "-c", CLAIM, str(d)], capture_output=True, text=True, timeout=120)
        assert other.returncode == 1 and f"data directory {d} is in use by process {os.getpid()}" in other.stderr
        (d / "ppam.lock.pid").unlink()
        other = subprocess.run([sys.executable, "-c", CLAIM, str(d)], capture_output=True, text=True, timeout=120)
        assert other.returncode == 1 and f"data directory {d} is in use by process (unknown)" in other.stderr
    finally:
        held.release()
    free = subprocess.run([sys.executable, "-c", CLAIM, str(d)], capture_output=True, text=True, timeout=120)
    assert free.returncode == 0, free.stderr


def test_a_second_ppam_run_is_refused_after_ppam_lock_is_deleted_and_the_first_run_carries_on(tmp_path: Path) -> None:
    d = tmp_path / "data"
    first = ppam("run", "--data", str(d), "--set", "run.duration_s=30")
    try:
        deadline = time.monotonic() + 120
        while not [r for r in runs_in(d) if r.status == "running"]:
            assert first.poll() is None and time.monotonic() < deadline, first.communicate()
            time.sleep(0.1)
        (d / "ppam.lock").unlink()
        second = ppam("run", "--data", str(d), "--set", "run.duration_s=0.5", "--set", "energy.start_s=0.1")
        err = second.communicate(timeout=120)[1]
        rc = second.returncode
        assert rc == 2 and f"data directory {d} is in use by process {first.pid}" in err, (rc, err)
        (run,) = runs_in(d)
        assert run.status == "running" and first.poll() is None
    finally:
        first.send_signal(signal.SIGINT)
        first.wait(60)
    (run,) = runs_in(d)
    assert run.stop["reason"] == "shutdown"  # ended by its own process, not by the second


def test_sigterm_of_ppam_serve_mid_run_ends_the_run_aborted_with_a_shutdown_event(op: httpx.Client,
                                                                                  served: Served) -> None:
    """Last in this module: it stops the module's service."""
    run_id = op.post("/api/runs", json={"run": {"duration_s": 30.0}}).json()["id"]
    wait_status(op, run_id, ("running",))
    while op.get(f"/api/runs/{run_id}").json()["samples"] < 250:  # 0.5 s into the run
        time.sleep(0.05)
    served.proc.send_signal(signal.SIGTERM)
    rc = served.proc.wait(30)
    log = served.log()
    assert rc == 0, log
    assert "resource_tracker" not in log and "leaked" not in log, log
    store = RunStore.in_dir(served.data_dir, readonly=True)
    try:
        rec, events, rows = store.get_run(run_id), store.events(run_id), store.read_samples(run_id)
    finally:
        store.close()
    assert rec.status == "aborted" and rec.stop["reason"] == "shutdown"
    kinds = [e.kind for e in events]
    assert "shutdown" in kinds and not any(e.kind == "estop" for e in events), kinds
    assert tuple(rows[-1, SIG].astype(int)) == SAFE_SIGNALS
    assert rec.stop["samples"] == rows.shape[0]
    shutdown_t = next(e.t_s for e in events if e.kind == "shutdown")
    print(f"FIGURE SIGTERM mid-run: exit {rc}, run aborted ended_by=shutdown at t_s = {shutdown_t:.3f} s, "
          f"{rows.shape[0]} samples, last valve signals {rows[-1, SIG].astype(int).tolist()}")
