"""Stored runs as identification records (ppam_core.identification.record)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ppam_core.config import ConfigError, build_config, parse_set
from ppam_core.identification.record import CHANNELS, Record, record_from_columns
from server.runs.storage import COLUMNS, DB_FILE, RunStore


def run_records(data_dir: Path, run_ids: Sequence[int], sets: Sequence[str] = (),
                needs: tuple[str, ...] = CHANNELS + ("valves",)) -> list[Record]:
    """Each run with the configuration it ran with (then `sets` on top); a missing run or
    directory is a ConfigError naming it."""
    if not (data_dir / DB_FILE).exists():
        raise ConfigError([f"--data {data_dir}: no {DB_FILE} there (no recorded runs)"])
    store = RunStore.in_dir(data_dir, readonly=True)
    try:
        records = []
        for run_id in run_ids:
            run = store.get_run(run_id)
            if run is None:
                raise ConfigError([f"--run {run_id}: no such run in {data_dir}"])
            cfg = build_config(run.config, [parse_set(s) for s in sets])
            records.append(record_from_columns(f"run {run_id}", COLUMNS, store.read_samples(run_id), cfg, needs))
        return records
    finally:
        store.close()
