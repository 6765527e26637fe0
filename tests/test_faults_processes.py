"""Process faults: `kill -9` of the rig process mid-run, and the death of the
process that owns the RigClient (the web process) mid-run. Real processes, real SQLite
files in tmp_path; every figure is taken from the stored data and the run time of the last
telemetry received before the kill, not from wall-clock races.

(test_controller_process.py already checks that a lost parent aborts the run, logs the e-stop
and stops the controller; the test here adds what it does not: the data are complete and
contiguous up to the kill and the last stored valve signals are the safe state.)

How much is lost and how soon the run ends depend on the host's scheduling: the scenarios
return those figures, the tests print them, and tests/bench/test_bench_recovery.py judges them
against their targets (loss <= 100 ms, run ended <= 1 s of run time after the death).
"""

from __future__ import annotations

import csv
import io
import json
import os
import queue
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from ppam_core.records import COL, COLUMNS
from ppam_core.signals import SAFE_SIGNALS
from server.control.rig_client import RigClient, wait_for
from server.control.rt_loop import chunk_ticks
from server.runs.document import load_run_document
from server.runs.export import csv_column_names, csv_text
from server.runs.mat_export import mat_bytes
from server.runs.storage import RunStore

REPO = Path(__file__).resolve().parents[1]
PERIOD_S = 0.002
CHUNK_TICKS = chunk_ticks(PERIOD_S)
SIG = slice(COL["m1_inlet_a"], COL["m1_inlet_a"] + 8)
LONG_RUN = {"run": {"duration_s": 30.0}}
SHORT_RUN = {"run": {"duration_s": 1.0}, "energy": {"start_s": 0.5}}


def latest_run_telemetry(sub: queue.Queue, run_id: int, min_t_s: float, tick_mod: tuple[int, int] = (1, 0),
                         timeout_s: float = 20.0) -> tuple[dict, float]:
    """The newest telemetry message of the run (nothing newer queued) once its t_s >= min_t_s
    and its tick % tick_mod[0] == tick_mod[1]; and time.monotonic() when it was taken."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = sub.get(timeout=5.0)
        if (msg.get("kind") == "telemetry" and msg.get("run_id") == run_id and msg["t_s"] >= min_t_s
                and msg["tick"] % tick_mod[0] == tick_mod[1] and sub.empty()):
            return msg, time.monotonic()
    raise AssertionError(f"no telemetry of run {run_id} past {min_t_s} s")


def assert_contiguous(rows: np.ndarray) -> None:
    """Every tick from 0 on, none missing or repeated."""
    t = rows[:, COL["t_s"]]
    assert rows.shape[0] > 0 and t[0] == 0.0
    assert np.allclose(np.diff(t), PERIOD_S)


def kill_9_of_the_controller_mid_run(tmp_path: Path) -> dict:
    """The scenario, its functional guarantees asserted; returns the figures."""
    client = RigClient("sim", tmp_path).start()
    try:
        sub = client.subscribe(maxlen=5000)
        run_id = client.start_run(LONG_RUN)
        old_pid = client.pid
        # kill late in a chunk, 40 of its 45 ticks done (telemetry comes every 10 ticks, after
        # that tick's chunk hand-over): the worst phase the telemetry can pin down in run time
        last, taken = latest_run_telemetry(sub, run_id, 1.0, tick_mod=(CHUNK_TICKS, 40))
        os.kill(old_pid, signal.SIGKILL)
        killed = time.monotonic()
        assert wait_for(lambda: not client.alive(), 5)
        store = RunStore.in_dir(tmp_path, readonly=True)
        assert store.get_run(run_id).status == "running"  # nobody was left to say otherwise

        # the data up to the kill are stored, contiguous from tick 0 (how close: the loss figure)
        rows = store.read_samples(run_id)
        assert_contiguous(rows)
        t_kill = last["t_s"]  # the kill in run time: the last telemetry received before it
        figures = {"loss_s": t_kill - rows[-1, COL["t_s"]], "telemetry_to_kill_s": killed - taken,
                   "stored_ticks": rows.shape[0], "t_kill_s": t_kill}
        assert rows.shape[0] % CHUNK_TICKS == 0  # only whole chunks, no torn one
        extras = store.read_extras(run_id)
        assert extras.accumulators.shape == (rows.shape[0] + 1, 8)

        # a fresh controller (new pid) marks the run aborted, saying why
        client.start()
        assert client.pid != old_pid and client.health()["pid"] == client.pid
        rec = store.get_run(run_id)
        assert rec.status == "aborted" and rec.ended
        aborted = [e for e in store.events(run_id) if e.kind == "aborted"]
        assert len(aborted) == 1 and "died" in aborted[0].detail["reason"]

        # ... and the recorded part downloads, as the web process builds it
        doc = load_run_document(store, run_id)
        assert doc.status == "aborted" and np.array_equal(doc.rows, rows)
        parsed = list(csv.reader(io.StringIO(csv_text(doc.columns, doc.rows))))
        assert tuple(csv_column_names(parsed[0])) == COLUMNS and len(parsed) == rows.shape[0] + 1
        assert np.allclose(np.array(parsed[1:], dtype=float), rows, rtol=1e-8, atol=1e-12)
        assert mat_bytes(doc)[:6] == b"MATLAB"

        # the next experiment runs to the end
        assert client.health()["state"] == "idle"
        next_id = client.start_run(SHORT_RUN)
        assert wait_for(lambda: store.get_run(next_id).status in ("done", "aborted", "failed"), 20)
        assert store.get_run(next_id).status == "done" and store.sample_count(next_id) == 500
        return figures
    finally:
        client.shutdown()


def test_kill_9_of_the_controller_mid_run_keeps_whole_chunks_and_the_next_run_completes(tmp_path):
    f = kill_9_of_the_controller_mid_run(tmp_path)
    print(f"FIGURE kill9 loss_s={f['loss_s']:.4f} (+{f['telemetry_to_kill_s'] * 1e3:.1f} ms from telemetry to kill) "
          f"stored_ticks={f['stored_ticks']} t_kill={f['t_kill_s']:.3f}")


PARENT = textwrap.dedent("""
    import json, sys
    from server.control.rig_client import RigClient
    if __name__ == "__main__":
        c = RigClient("sim", sys.argv[1]).start()
        sub = c.subscribe(maxlen=5000)
        run_id = c.start_run(json.loads(sys.argv[2]))
        print(json.dumps({"pid": c.pid, "run_id": run_id}), flush=True)
        while True:  # relay the run's telemetry times until killed
            msg = sub.get()
            if msg.get("kind") == "telemetry" and msg.get("run_id") == run_id:
                print(json.dumps({"t_s": msg["t_s"]}), flush=True)
""")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"  # a zombie is not alive
    except (FileNotFoundError, ProcessLookupError):
        return False


def sigkill_of_the_owning_process(tmp_path: Path) -> dict:
    """The scenario, its functional guarantees asserted; returns the figures."""
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script), str(tmp_path / "data"), json.dumps(LONG_RUN)],
                              stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        info = json.loads(parent.stdout.readline())
        while True:
            t_kill = json.loads(parent.stdout.readline())["t_s"]  # the newest the parent relayed
            if t_kill >= 0.5:
                break
        parent.kill()  # SIGKILL
        killed = time.monotonic()
        parent.wait(5)
        store = RunStore.in_dir(tmp_path / "data", readonly=True)
        assert wait_for(lambda: store.get_run(info["run_id"]).status == "aborted", 30)
        aborted_after_s = time.monotonic() - killed  # wall time, for the record
        assert wait_for(lambda: not _alive(info["pid"]), 30)  # the controller left

        rows = store.read_samples(info["run_id"])
        assert_contiguous(rows)
        events = store.events(info["run_id"])
        trip = [e for e in events if e.kind == "trip"]
        assert len(trip) == 1 and trip[0].detail == {"reason": "estop", "source": "parent_lost"}
        # the e-stop event itself is the run's, or the rig's when the loop had already ended the
        # run on the trip by the time it was written (both orders happen on a loaded host)
        estops = [e.detail for e in [*events, *store.events(None)] if e.kind == "estop"]
        assert estops == [{"source": "parent_lost"}]
        # the loop kept recording until it made the rig safe: nothing before the death is lost
        t_end = trip[0].t_s  # end of the last tick, in run time
        assert t_end == pytest.approx(rows.shape[0] * PERIOD_S)
        assert rows[-1, COL["t_s"]] >= t_kill
        # the last tick wrote the safe state: inlets closed, exhausts open (supply off, vent on)
        assert rows[-1, SIG].tolist() == list(SAFE_SIGNALS)
        rec = store.get_run(info["run_id"])
        assert rec.stop["exit_status"] == "aborted" and rec.stop["ticks"] == rows.shape[0]
        assert rec.loop["ticks"] == rows.shape[0]
        return {"run_time_to_end_s": t_end - t_kill, "wall_to_aborted_s": aborted_after_s, "ticks": rows.shape[0]}
    finally:
        parent.kill()
        parent.wait(5)


def test_sigkill_of_the_owning_process_vents_and_ends_the_run_with_the_data_intact(tmp_path):
    f = sigkill_of_the_owning_process(tmp_path)
    print(f"FIGURE parent_death run_time_to_end_s={f['run_time_to_end_s']:.4f} "
          f"wall_to_aborted_s={f['wall_to_aborted_s']:.3f} ticks={f['ticks']}")
