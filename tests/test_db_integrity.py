"""A damaged runs.sqlite (8 KiB of random bytes written into the middle of a real database of
four runs): `ppam serve` refuses to start and says how to recover, without touching the file;
`ppam db check` reports it; `ppam db recover` moves it aside and copies the runs that still read,
whole and unchanged, into a fresh runs.sqlite, on which `ppam run` works again."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from server.runs.storage import N_COLUMNS, N_EXTRA, RunStore

PPAM = Path(sys.executable).with_name("ppam")
RUNS, CHUNKS, ROWS = 4, 30, 45


def ppam(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(PPAM), *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PPAM_TOKEN": "test-operator-token-0123456789"})


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_damaged_runs_sqlite_refuses_to_start_and_recover_keeps_the_runs_that_read(tmp_path: Path) -> None:
    data = tmp_path / "data"
    rng = np.random.default_rng(1)
    store = RunStore.in_dir(data)
    originals = {}
    for r in range(RUNS):
        run_id = store.create_run({"run": {"duration_s": r + 1}}, {}, "sim", "queued")
        for c in range(CHUNKS):
            store.append_chunk(run_id, c, c * ROWS, rng.normal(size=(ROWS, N_COLUMNS)), rng.normal(size=(ROWS, N_EXTRA)))
        store.add_event(run_id, 0.0, "start", {"n": r})
        store.set_status(run_id, "done", {"ticks": CHUNKS * ROWS}, {})
        originals[run_id] = store.read_samples(run_id)
    series_id = store.create_series({"kind": "grid", "grid": {"controller.ps_nm": [10.0, 20.0, 30.0, 40.0]}})
    for i, run_id in enumerate(originals):
        store.add_series_run(series_id, {"run_id": run_id, "index": i, "point": i, "values": {"controller.ps_nm": 10.0 * (i + 1)},
                                         "objective": 1.0, "tracking_rms_deg": 0.1, "counted": True})
    store.close()
    db = data / "runs.sqlite"
    with open(db, "r+b") as fh:  # 8 KiB of random bytes into the middle of the file
        fh.seek(db.stat().st_size // 2)
        fh.write(np.random.default_rng(8).bytes(8192))
    damaged = digest(db)

    served = ppam("serve", "--port", "0", "--data", str(data))
    assert served.returncode == 2, served.stderr
    assert f"{db} is damaged (PRAGMA quick_check:" in served.stderr
    assert f"ppam db recover --data {data}" in served.stderr
    assert digest(db) == damaged  # nothing was written into it

    check = ppam("db", "check", "--data", str(data), "--json")
    assert check.returncode == 1 and json.loads(check.stdout)["ok"] is False

    rec = ppam("db", "recover", "--data", str(data), "--json")
    assert rec.returncode == 0, rec.stderr
    doc = json.loads(rec.stdout)
    assert digest(Path(doc["damaged"])) == damaged  # moved aside as it was
    assert sorted(doc["runs_recovered"] + doc["runs_unreadable"]) == list(originals)
    assert doc["runs_recovered"] and doc["runs_unreadable"]  # this damage costs some runs, not all
    store = RunStore.in_dir(data, readonly=True)
    try:
        for run_id in doc["runs_recovered"]:
            assert np.array_equal(store.read_samples(run_id), originals[run_id])
            assert store.get_run(run_id).status == "done" and store.events(run_id)[0].detail == {"n": run_id - 1}
        for run_id in doc["runs_unreadable"]:
            assert store.get_run(run_id) is None
        assert doc["series_recovered"] == 1  # the series and its recovered runs: a resume makes the lost ones again
        assert [r.run_id for r in store.series_runs(series_id)] == sorted(doc["runs_recovered"])
    finally:
        store.close()
    assert ppam("db", "check", "--data", str(data)).returncode == 0

    run = ppam("run", "--data", str(data), "--json", "--set", "run.duration_s=0.5", "--set", "energy.start_s=0.1")
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["run_id"] == RUNS + 1  # ids continue after the recovered ones
    print(f"FIGURE db recover: runs recovered {doc['runs_recovered']}, unreadable {doc['runs_unreadable']}; "
          f"problems: {doc['problems'][:2]}")
