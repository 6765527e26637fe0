"""Faults at the service level, through a real `ppam serve` (web process + rig process,
simulated rig, SQLite on disk): `kill -9` of the controller mid-run, and `kill -9` of the web
process mid-run followed by a fresh `ppam serve` on the same data directory, which starts with
the e-stop latched by the dying controller until an operator resets it. (`kill -9` of the rig
process under its own client, without the web process: tests/test_faults_processes.py.)

The tests assert what must hold on any host (a new controller, the run aborted and stored
intact, downloads, the next run done). How fast (the restart, the data lost, the run ended and
the controller gone after the kill) depends on the host: the scenarios return those figures,
the tests print them (`pytest -s ... | grep FIGURE`) and tests/bench/test_bench_recovery.py
judges them against their targets; docs/reliability.md ("Service-level faults").
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import threading
import time
from pathlib import Path

import httpx
import websockets
from mat_reader import load_mat
from serve_process import TOKEN, start_serve, stop_serve, wait_status

from ppam_core.records import COLUMNS
from server.control.latch import load_latch
from server.control.rig_client import wait_for
from server.runs.export import GAIN_COLUMNS, csv_header
from server.runs.storage import RunStore

AUTH = {"Authorization": f"Bearer {TOKEN}"}
PERIOD_S = 0.002


class TelemetryWatch:
    """The newest run telemetry seen on /ws/telemetry: (t_s, monotonic time of arrival)."""

    def __init__(self, url: str, run_id: int):
        self.url, self.run_id = url.replace("http://", "ws://") + "/ws/telemetry", run_id
        self.last: tuple[float, float] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self._thread.start()

    async def _main(self) -> None:
        async with websockets.connect(self.url, additional_headers=AUTH, open_timeout=60, ping_interval=None) as ws:
            while not self._stop.is_set():
                try:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if msg.get("kind") == "telemetry" and msg.get("run_id") == self.run_id:
                    self.last = (float(msg["t_s"]), time.monotonic())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


def _check_downloads(api: httpx.Client, run_id: int, samples: int) -> None:
    csv = api.get(f"/api/runs/{run_id}/data.csv")
    assert csv.status_code == 200
    lines = csv.text.strip().splitlines()
    assert lines[0].split(",") == csv_header(COLUMNS + GAIN_COLUMNS) and len(lines) == samples + 1
    t = [float(line.split(",")[0]) for line in lines[1:]]
    assert t == sorted(t)
    mat = api.get(f"/api/runs/{run_id}/data.mat")
    assert mat.status_code == 200
    m = load_mat(mat.content)
    assert m["theta_rad"].shape == (samples,) and str(m["status"]) == "aborted"
    # the PDF report renders the same stored document as report.json (an aborted run's PDF is
    # downloaded in test_browser.py, after an e-stop): here, seconds of matplotlib for nothing new
    assert api.get(f"/api/runs/{run_id}/report.json").status_code == 200


def _state(pid: int) -> str | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("State:"):
                return line.split()[1]
    except FileNotFoundError:
        return None
    return None


def kill_9_of_the_controller_mid_run(tmp_path: Path) -> dict:
    """The scenario, its functional guarantees asserted; returns the figures."""
    s = start_serve(tmp_path / "data")
    try:
        with httpx.Client(base_url=s.url, headers=AUTH, timeout=30.0) as op:
            pid0 = op.get("/api/health").json()["controller_pid"]
            run_id = op.post("/api/runs", json={"run": {"duration_s": 30.0}}).json()["id"]
            wait_status(op, run_id, ("running",))
            watch = TelemetryWatch(s.url, run_id)
            assert wait_for(lambda: watch.last is not None and watch.last[0] >= 1.0, 30)
            t_s, seen_at = watch.last
            os.kill(pid0, signal.SIGKILL)
            killed_at = time.monotonic()
            watch.close()
            run_time_at_kill = t_s + (killed_at - seen_at)

            # the supervisor starts a new controller; health names it
            pid1 = None
            while time.monotonic() - killed_at < 60:
                h = op.get("/api/health").json()
                if h["status"] == "ok" and h["controller_pid"] not in (None, pid0):
                    pid1 = h["controller_pid"]
                    break
                time.sleep(0.05)
            restart_s = time.monotonic() - killed_at
            assert pid1 is not None and h["controller_restarts"] >= 1 and h["controller"]["state"] == "idle"

            run = wait_status(op, run_id, ("done", "aborted", "failed"), timeout_s=30)
            assert run["status"] == "aborted"
            assert any(e["kind"] == "aborted" and "died" in e["detail"]["reason"] for e in run["events"])
            samples = run["samples"]
            stored_end_s = (samples - 1) * PERIOD_S
            assert samples > 0
            _check_downloads(op, run_id, samples)

            nxt = op.post("/api/runs", json={"run": {"duration_s": 1.0}, "energy": {"start_s": 0.5}})
            assert nxt.status_code == 201, nxt.text
            done = wait_status(op, nxt.json()["id"], ("done", "aborted", "failed"))
            assert done["status"] == "done" and done["samples"] == 500
            return {"restart_s": restart_s, "run_time_at_kill_s": run_time_at_kill, "stored_end_s": stored_end_s,
                    "samples": samples, "lost_s": run_time_at_kill - stored_end_s}
    finally:
        stop_serve(s)


def test_kill_9_of_the_controller_mid_run(tmp_path: Path) -> None:
    f = kill_9_of_the_controller_mid_run(tmp_path)
    print(f"FIGURE service kill -9 controller: new controller_pid after {f['restart_s']:.2f} s, "
          f"run time at kill {f['run_time_at_kill_s']:.3f} s, stored up to {f['stored_end_s']:.3f} s "
          f"({f['samples']} samples), lost {f['lost_s'] * 1e3:.0f} ms; next run done")


def kill_9_of_the_web_process_mid_run_then_restart(tmp_path: Path) -> dict:
    """The scenario, its functional guarantees asserted; returns the figures."""
    data = tmp_path / "data"
    s = start_serve(data)
    try:
        with httpx.Client(base_url=s.url, headers=AUTH, timeout=30.0) as op:
            h = op.get("/api/health").json()
            assert h["web_pid"] == s.proc.pid
            ctl = h["controller_pid"]
            run_id = op.post("/api/runs", json={"run": {"duration_s": 30.0}}).json()["id"]
            wait_status(op, run_id, ("running",))
            assert wait_for(lambda: op.get(f"/api/runs/{run_id}").json()["samples"] > 0, 30)
        store = RunStore.in_dir(data, readonly=True)
        os.kill(s.proc.pid, signal.SIGKILL)
        killed_at = time.monotonic()
        s.proc.wait(5)
        ended_s = exited_s = None
        while time.monotonic() - killed_at < 60 and (ended_s is None or exited_s is None):
            if ended_s is None and store.get_run(run_id).status != "running":
                ended_s = time.monotonic() - killed_at
            if exited_s is None and _state(ctl) in (None, "Z"):
                exited_s = time.monotonic() - killed_at
            time.sleep(0.005)
        rec = store.get_run(run_id)
        events = store.events(run_id)
        samples = store.sample_count(run_id)
        store.close()
        assert rec.status == "aborted" and ended_s is not None and exited_s is not None, (rec.status, ended_s)
        assert any(e.kind == "estop" and e.detail.get("source") == "parent_lost" for e in events), [  # vented
            (e.kind, e.detail) for e in events]
        assert samples > 0
    finally:
        stop_serve(s)

    s2 = start_serve(data)  # the service comes back on the same data directory
    try:
        with httpx.Client(base_url=s2.url, headers=AUTH, timeout=30.0) as op:
            run = op.get(f"/api/runs/{run_id}").json()
            assert run["status"] == "aborted" and run["samples"] == samples
            _check_downloads(op, run_id, samples)
            # the controller's parent_lost e-stop is latched in the data directory (written
            # when it tripped, nobody was left to write it at a shutdown): the new service
            # starts tripped with that cause, refuses runs, until an operator resets it
            ctl = op.get("/api/health").json()["controller"]
            assert ctl["state"] == "tripped" and ctl["trip"]["reason"] == "estop"
            assert ctl["trip"]["detail"]["source"] == "parent_lost" and ctl["trip"]["detail"]["restored"]
            assert op.post("/api/lease", json={}).status_code == 200
            runs_before = len(op.get("/api/runs").json())
            refused = op.post("/api/runs", json={"run": {"duration_s": 1.0}, "energy": {"start_s": 0.5}})
            assert refused.status_code == 409, refused.text
            assert "estop, source=parent_lost, latched before this service started" in refused.json()["detail"]
            assert len(op.get("/api/runs").json()) == runs_before  # nothing ran
            assert op.post("/api/reset").status_code == 200
            assert load_latch(data) is None
            audit = [e for e in op.get("/api/events").json() if e["kind"] == "audit"]
            assert audit[-1]["detail"]["action"] == "reset" and audit[-1]["detail"]["who"] == "api-token"
            assert op.get("/api/health").json()["controller"]["state"] == "idle"
        return {"aborted_s": ended_s, "controller_exited_s": exited_s, "samples": samples}
    finally:
        stop_serve(s2)


def test_kill_9_of_the_web_process_mid_run_then_restart(tmp_path: Path) -> None:
    f = kill_9_of_the_web_process_mid_run_then_restart(tmp_path)
    print(f"FIGURE service kill -9 web: run aborted (stored) {f['aborted_s'] * 1e3:.0f} ms after the kill, "
          f"controller exited after {f['controller_exited_s'] * 1e3:.0f} ms, {f['samples']} samples intact after restart")
