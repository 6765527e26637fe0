"""Stored runs as identification records (ppam_core.identification.record), and the fitted
conductance of a stored valve test."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ppam_core.config import ConfigError, build_config, parse_set
from ppam_core.identification.record import CHANNELS, VALVE_TEST_WINDOW_S, WINDOW_S, Record, record_from_columns
from ppam_core.identification.valve import valve_conductance
from ppam_core.identification.valve_verdict import valve_scale_key
from server.runs.storage import COLUMNS, DB_FILE, RunStore

VALVE_TEST = "valve_test"  # the summary `kind` of a run that a valve test stored (server/control/rig_service.py)


def run_records(data_dir: Path, run_ids: Sequence[int], sets: Sequence[str] = (),
                needs: tuple[str, ...] = CHANNELS + ("valves",)) -> list[Record]:
    """Each run with the configuration it ran with (then `sets` on top); a missing run or
    directory is a ConfigError naming it. A valve test's run is replayed in its shorter windows."""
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
            kind = (run.summary or {}).get("kind")
            name = f"run {run_id}" + (" (valve test)" if kind == VALVE_TEST else "")
            window_s = VALVE_TEST_WINDOW_S if kind == VALVE_TEST else WINDOW_S
            records.append(record_from_columns(name, COLUMNS, store.read_samples(run_id), cfg, needs, window_s))
        return records
    finally:
        store.close()


def valve_test_conductance(data_dir: Path, result: dict[str, Any], executor: Any = None) -> dict[str, Any]:
    """The pulsed valve's fitted conductance against the nominal, from the run the valve test
    stored (`result["run_id"]`), read back as `ppam identify --run` reads it. A test that stored
    no run or too short a record answers with the reason (verdict "not fitted")."""
    run_id = result.get("run_id")
    try:
        if run_id is None:
            raise ConfigError(["the test's samples were not stored (see the storage state)"])
        record = run_records(data_dir, [int(run_id)])[0]
    except ConfigError as exc:
        return {"key": valve_scale_key(result["muscle"], result["signal"]), "verdict": "not fitted",
                "note": "; ".join(exc.problems)}
    return valve_conductance(record, result["muscle"], result["signal"], executor).as_dict()

