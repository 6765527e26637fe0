"""A long run in a data directory without waiting for it in real time: `ppam_core.simulate`
(the real kernel) produces the samples, and RunStore stores them as the controller does (chunks
of 90 ms, status `done`, the energy summary). Used by the download test and benchmark, which
exercise the web process's export path, not the loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ppam_core.config import load_config
from ppam_core.simulate import simulate
from server.runs.storage import N_EXTRA, RunStore

CHUNK_S = 0.09  # as rt_loop.CHUNK_S


def store_simulated_run(data_dir: Path, duration_s: float, sample_time_s: float) -> int:
    cfg = load_config(sets=[f"run.duration_s={duration_s}", f"controller.sample_time_s={sample_time_s}",
                            f"model.pneumatics.valve_delay_s={sample_time_s / 2}"])  # must be below the period
    result = simulate(cfg)
    rows = result.records
    extra = np.zeros((rows.shape[0], N_EXTRA))
    extra[:, :8] = result.accumulators[1:]
    per_chunk = max(1, int(round(CHUNK_S / sample_time_s)))
    store = RunStore.in_dir(data_dir)
    try:
        run_id = store.create_run(cfg.model_dump(mode="json"), {"source": "tests/stored_runs.py"}, "sim",
                                  status="running")
        for chunk, tick0 in enumerate(range(0, rows.shape[0], per_chunk)):
            store.append_chunk(run_id, chunk, tick0, rows[tick0:tick0 + per_chunk], extra[tick0:tick0 + per_chunk])
        summary = {**result.summary(), "ticks": int(rows.shape[0]), "end": "completed"}
        store.set_status(run_id, "done", summary, {"ticks": int(rows.shape[0]), "period_s": sample_time_s})
    finally:
        store.close()
    return run_id
