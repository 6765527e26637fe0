"""Power-cut simulation: the whole process tree is killed at once with SIGKILL to its
process group, mid-run, while the controller is committing chunks and a reader polls the
database. Nothing gets a chance to clean up. Afterwards the database opens, passes
`PRAGMA integrity_check`, every run reads (record, samples, extras, events), and the next
controller to open the data directory marks the unfinished run aborted.

Two trees in turn on one data directory: a script owning a RigClient (the web process's
shape: parent + controller child), then `ppam run` (one process). What SIGKILL cannot show is
the loss of the OS page cache in a real power cut; with WAL and synchronous=NORMAL that may
drop the last commits but does not corrupt the database (SQLite's guarantee, not tested here).
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from ppam_core.records import COL
from server.control.rig_client import RigClient, wait_for
from server.runs.storage import DB_FILE, RunStore

REPO = Path(__file__).resolve().parents[1]
PPAM = Path(sys.executable).with_name("ppam")
MIN_TICKS_BEFORE_CUT = 250  # 0.5 s of the run stored

OWNER = textwrap.dedent("""
    import json, sys, time
    from server.control.rig_client import RigClient, wait_for
    from server.runs.storage import RunStore
    if __name__ == "__main__":
        c = RigClient("sim", sys.argv[1]).start()
        store = RunStore.in_dir(sys.argv[1], readonly=True)
        done_id = c.start_run({"run": {"duration_s": 0.4}, "energy": {"start_s": 0.2}})
        wait_for(lambda: store.get_run(done_id).status == "done", 20)
        run_id = c.start_run({"run": {"duration_s": 30.0}})
        print(json.dumps({"controller_pid": c.pid, "done_id": done_id, "run_id": run_id}), flush=True)
        time.sleep(120)
""")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def cut_power(proc: subprocess.Popen, data_dir: Path, run_id_of, other_pids=()) -> int:
    """Once the run (run_id_of(store) -> id or None) has MIN_TICKS_BEFORE_CUT ticks stored,
    SIGKILL the whole process group at once; returns the run id."""
    reader = RunStore.in_dir(data_dir, readonly=True)  # a reader polling all along, like the web process

    def ready():
        rid = run_id_of(reader)
        return rid is not None and reader.sample_count(rid) >= MIN_TICKS_BEFORE_CUT

    try:
        assert wait_for(ready, 60, poll_s=0.01), "the run never got going"
        run_id = run_id_of(reader)
        os.killpg(proc.pid, signal.SIGKILL)  # the tree's group: start_new_session made proc its leader
        proc.wait(10)
        for pid in other_pids:
            assert wait_for(lambda pid=pid: not _alive(pid), 10)
    finally:
        reader.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    return run_id


def assert_database_opens_and_every_run_reads(data_dir: Path) -> dict[int, str]:
    db = data_dir / DB_FILE
    con = sqlite3.connect(db)  # read-write: replays the WAL left behind
    try:
        assert con.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    finally:
        con.close()
    store = RunStore.in_dir(data_dir, readonly=True)
    statuses = {}
    try:
        for rec in store.list_runs():
            full = store.get_run(rec.id)
            assert full is not None and full.config
            rows = store.read_samples(rec.id)
            assert rows.shape[0] == store.sample_count(rec.id) > 0
            t = rows[:, COL["t_s"]]
            assert t[0] == 0.0 and np.allclose(np.diff(t), 0.002)  # contiguous, whole chunks only
            assert store.read_extras(rec.id).accumulators.shape == (rows.shape[0] + 1, 8)
            assert store.events(rec.id)[0].kind == "start"
            statuses[rec.id] = full.status
    finally:
        store.close()
    return statuses


def test_power_cut_of_the_whole_process_tree_mid_run_leaves_a_database_that_opens_and_reads(tmp_path):
    data = tmp_path / "data"
    # 1. a script owning a RigClient (+ its controller child): one run done, one cut
    script = tmp_path / "owner.py"
    script.write_text(OWNER)
    owner = subprocess.Popen([sys.executable, str(script), str(data)], stdout=subprocess.PIPE, text=True,
                             cwd=REPO, start_new_session=True)
    try:
        info = json.loads(owner.stdout.readline())
    except Exception:
        os.killpg(owner.pid, signal.SIGKILL)
        owner.wait(10)
        raise
    cut = cut_power(owner, data, lambda store: info["run_id"], other_pids=[info["controller_pid"]])
    wal = data / (DB_FILE + "-wal")
    assert wal.exists()  # the crash left its WAL behind, for the next open to recover
    print(f"FIGURE power_cut wal_bytes={wal.stat().st_size}")
    statuses = assert_database_opens_and_every_run_reads(data)
    assert statuses == {info["done_id"]: "done", cut: "running"}  # as the cut left them

    # 2. `ppam run` on the same data: it marks the cut run aborted on start, then is cut itself
    runner = subprocess.Popen([str(PPAM), "run", "--data", str(data), "--set", "run.duration_s=30", "--json"],
                              stdout=subprocess.DEVNULL, stderr=(tmp_path / "run.err").open("w"), cwd=REPO,
                              start_new_session=True)

    def newest_run(store):
        runs = store.list_runs(limit=1)
        return runs[0].id if runs and runs[0].id > cut else None

    cut2 = cut_power(runner, data, newest_run)
    statuses = assert_database_opens_and_every_run_reads(data)
    assert statuses == {info["done_id"]: "done", cut: "aborted", cut2: "running"}

    # 3. a fresh RigClient on the same data directory marks the unfinished run aborted
    client = RigClient("sim", data).start()
    try:
        assert client.health()["state"] == "idle"
        store = RunStore.in_dir(data, readonly=True)
        for run_id in (cut, cut2):
            rec = store.get_run(run_id)
            assert rec.status == "aborted" and rec.ended
            assert [e.kind for e in store.events(run_id)][-1] == "aborted"
        assert store.get_run(info["done_id"]).status == "done"
    finally:
        client.shutdown()
    assert assert_database_opens_and_every_run_reads(data) == {info["done_id"]: "done", cut: "aborted",
                                                                cut2: "aborted"}
