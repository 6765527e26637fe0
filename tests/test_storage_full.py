"""A full disk under a real `ppam serve`: the data directory is a real 4 MiB tmpfs (mounted by
this test; it needs root, or CAP_SYS_ADMIN, and is skipped, saying so, where mounting is not
permitted). The disk is filled by a file written from the test process while a run is
recording, the way another program would fill it.

Checked: a run that cannot fit is refused up front (507, with the estimate); a storage write
failure ends the running run at once in the safe state; while nothing can be written every
state change answers 507 with a message (never 500) and health says `storage: error`; once
space returns, the run's status (`failed`) and its events, kept in memory meanwhile, are
written, `summary.samples` equals the rows actually stored, and the rig works again after a reset.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import time
from pathlib import Path

import httpx
import pytest
import websockets
from serve_process import AUTH, start_serve, stop_serve, wait_status

from hardware.sim_rig import SimRig
from ppam_core.signals import SAFE_SIGNALS
from server.control.rig_service import RigService
from server.datadir import StartRefused

FS_BYTES = 4 * 1024 * 1024
RUN = {"run": {"duration_s": 10.0}, "controller": {"sample_time_s": 0.005}}  # 2000 ticks, ~0.7 MB


@pytest.fixture()
def small_fs(tmp_path: Path) -> Path:
    mnt = tmp_path / "fs"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={FS_BYTES}", "tmpfs", str(mnt)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here (needs root): {done.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(directory: Path) -> int:
    written = 0
    with open(directory / "filler", "wb") as fh:
        try:
            while True:
                fh.write(b"\0" * 65536)
                fh.flush()
                written += 65536
        except OSError:
            pass
    return written


def idle_signals(url: str) -> list[int]:
    async def main() -> list[int]:
        async with websockets.connect(url.replace("http://", "ws://") + "/ws/telemetry", additional_headers=AUTH) as ws:
            while True:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if msg.get("kind") == "telemetry" and msg.get("run_id") is None:
                    return msg["signals"]
    return asyncio.run(main())


def wait_health(c: httpx.Client, ok, timeout_s: float = 60.0) -> tuple[dict, float]:
    t0 = time.monotonic()
    while True:
        h = c.get("/api/health").json()
        if ok(h) or time.monotonic() - t0 > timeout_s:
            return h, time.monotonic() - t0
        time.sleep(0.05)


def test_a_full_disk_fails_the_run_at_once_keeps_its_record_and_answers_507(small_fs: Path) -> None:
    data = small_fs / "data"
    s = start_serve(data)
    try:
        with httpx.Client(base_url=s.url, headers=AUTH, timeout=30.0) as c:
            c.post("/api/lease", json={})
            too_big = c.post("/api/runs", json={"run": {"duration_s": 30.0}})
            assert too_big.status_code == 507 and "would not fit" in too_big.json()["detail"]
            assert "MB free" in too_big.json()["detail"] and c.get("/api/runs").json() == []

            run_id = c.post("/api/runs", json=RUN).json()["id"]
            wait_status(c, run_id, ("running",))
            while (stored_at_fill := c.get(f"/api/runs/{run_id}").json()["samples"]) < 100:
                time.sleep(0.05)
            filled = fill(small_fs)
            h, ended_s = wait_health(c, lambda h: h["controller"]["activity"] is None)
            assert h["storage"] == "error" and "full" in h["storage_error"]
            ctl = h["controller"]
            assert ctl["state"] == "tripped" and ctl["trip"]["reason"] == "storage_error"
            # The run's status and events are kept in memory, or already stored: a small commit can
            # still fit in the WAL's pages after a checkpoint (seen on a loaded host). Never lost.
            assert (ctl["storage"]["pending_writes"] >= 1
                    or c.get(f"/api/runs/{run_id}").json()["status"] == "failed"), ctl["storage"]
            assert tuple(idle_signals(s.url)) == SAFE_SIGNALS

            for method, path, body in (("POST", "/api/runs", {"run": {"duration_s": 1.0}, "energy": {"start_s": 0.5}}),
                                       ("PATCH", "/api/config", {"controller": {"kp": 410.0}}),
                                       ("POST", "/api/reset", None),
                                       ("POST", "/api/valve-test", {"muscle": 1, "signal": "inlet_a"})):
                r = c.request(method, path, json=body)
                assert r.status_code == 507 and r.json()["detail"], (method, path, r.status_code, r.text)
            assert not (data / "config.toml").exists()

            (small_fs / "filler").unlink()
            h, recovered_s = wait_health(c, lambda h: h["storage"] == "ok")
            assert h["storage"] == "ok" and h["controller"]["storage"]["pending_writes"] == 0

            run = c.get(f"/api/runs/{run_id}").json()
            assert run["status"] == "failed" and run["ended_by"] == "storage_error"
            assert run["stop"]["samples"] == run["samples"] < run["stop"]["ticks"]
            trips = [e for e in run["events"] if e["kind"] == "trip"]
            assert len(trips) == 1 and trips[0]["detail"]["reason"] == "storage_error"
            assert "database or disk is full" in trips[0]["detail"]["error"]
            assert any(e["kind"] == "storage_recovered" for e in c.get("/api/events").json())

            assert c.post("/api/reset").status_code == 200
            nxt = wait_status(c, c.post("/api/runs", json={"run": {"duration_s": 1.0}, "energy": {"start_s": 0.5}})
                              .json()["id"], ("done", "aborted", "failed"))
            assert nxt["status"] == "done"
            # run time from the fill to the trip, at most: the fill began after `stored_at_fill` ticks
            # were stored (and the loop is at most one 90 ms chunk ahead of the store)
            late_s = trips[0]["t_s"] - stored_at_fill * RUN["controller"]["sample_time_s"]
            print(f"FIGURE full disk: filled with {filled / 1e6:.2f} MB after {stored_at_fill} stored ticks; trip "
                  f"at run time {trips[0]['t_s']:.3f} s (<= {late_s * 1e3:.0f} ms of run time after the fill); "
                  f"controller idle {ended_s * 1e3:.0f} ms (wall, polled) after; stored {run['samples']} of "
                  f"{run['stop']['ticks']} ticks; storage ok {recovered_s:.1f} s after the space returned")
    finally:
        stop_serve(s)


def test_the_estop_latch_is_recorded_on_a_full_disk_and_the_next_service_starts_tripped(small_fs: Path) -> None:
    data = small_fs / "data"
    svc = RigService(SimRig(), data).start()
    try:
        fill(small_fs)
        assert shutil.disk_usage(small_fs).free == 0
        svc.estop("api-token")
        stored = json.loads((data / "latch.json").read_text())  # on disk when estop() returns
        assert stored["reason"] == "estop" and stored["detail"] == {"source": "api-token"}
    finally:
        svc.shutdown()

    svc = RigService(SimRig(), data)  # the disk still full
    try:
        h = svc.health()
        assert h["state"] == "tripped" and h["trip"]["reason"] == "estop"
        assert h["trip"]["detail"]["source"] == "api-token" and h["trip"]["detail"]["restored"] is True
    finally:
        svc.shutdown()


def test_a_service_refuses_to_start_when_the_disk_has_no_room_for_its_latch(small_fs: Path) -> None:
    data = small_fs / "data"
    data.mkdir()
    fill(small_fs)
    with pytest.raises(StartRefused, match=f"cannot reserve {data / 'latch.json'} .*: the disk is full"):
        RigService(SimRig(), data, claim=False)  # as in ppam serve's rig process: the web process holds the lock
    assert not (data / "latch.json").exists() and not (data / "runs.sqlite").exists()
