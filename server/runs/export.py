"""Writing runs and simulations to files: CSV time series, the resolved config as TOML, JSON.

A CSV's header cells are `name [unit]` (`p1_bar [bar gauge]`, `kp [1/s^2]`): the name as the
stored column (ppam_core.records.COLUMN_SPECS), the unit in brackets, pressures saying gauge or
abs; `csv_column_names` reads the names back.

A run's exports carry the PID gains in force at every tick (columns kp, kd, ki after
ppam_core.simulate.COLUMNS): the run's configured gains from t = 0, then each `set_gains`
event of the run from its run time `t_s` on (docs/reliability.md, "gain changes"). The column
helpers work on any block of rows, so a streamed export adds them chunk by chunk."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ppam_core.config import ExperimentConfig
from ppam_core.records import COLUMN_SPECS, Column

GAIN_COLUMNS = ("kp", "kd", "ki")
# u of (3.4), an angular acceleration: kp e + kd de/dt + ki integral(e dt) with e in rad, so 1/s^2, 1/s, 1/s^3
GAIN_SPECS = (
    Column("kp", "1/s^2", "proportional gain in effect at this tick"),
    Column("kd", "1/s", "derivative gain in effect at this tick"),
    Column("ki", "1/s^3", "integral gain in effect at this tick"),
)
EXPORT_SPECS = {c.name: c for c in (*COLUMN_SPECS, *GAIN_SPECS)}


def column_spec(name: str) -> Column:
    """Unit and description of an exported column (KeyError for a name no export writes)."""
    return EXPORT_SPECS[name]


def csv_header(columns: tuple[str, ...] | list[str]) -> list[str]:
    return [f"{name} [{column_spec(name).unit}]" for name in columns]


def csv_column_names(header: list[str]) -> list[str]:
    """The column names of a CSV header, with or without its `[unit]` suffixes."""
    return [cell.split(" [", 1)[0].strip() for cell in header]


def config_toml(cfg: ExperimentConfig) -> str:
    return tomli_w.dumps(cfg.model_dump(exclude_none=True))


PIECE_CHARS = 256 * 1024  # a streamed CSV piece: small next to the web process, large for the network


def csv_chunks(columns: tuple[str, ...] | list[str], batches: Iterable[np.ndarray]) -> Iterator[str]:
    """The CSV text (header `name [unit]`, then one line per row, 9 significant digits) in pieces
    of about PIECE_CHARS: a streamed download holds one batch of rows and one piece, not the run."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(csv_header(columns))
    for rows in batches:
        for row in rows:
            writer.writerow([f"{v:.9g}" for v in row])
            if buf.tell() >= PIECE_CHARS:
                yield buf.getvalue()
                buf.seek(0)
                buf.truncate()
    if buf.tell():
        yield buf.getvalue()


def csv_text(columns: tuple[str, ...] | list[str], rows: np.ndarray) -> str:
    return "".join(csv_chunks(columns, [rows]))


def gain_schedule(cfg: ExperimentConfig, events: list[dict[str, Any]]) -> np.ndarray:
    """(changes, 4): run time t_s and kp, kd, ki from then on; first row the configured gains at 0."""
    c = cfg.controller
    rows = [(0.0, c.kp, c.kd, c.ki)]
    for e in events:
        if e.get("kind") == "set_gains" and e.get("t_s") is not None:
            d = e["detail"]
            rows.append((float(e["t_s"]), float(d["kp"]), float(d["kd"]), float(d["ki"])))
    sched = np.array(rows)
    return sched[np.argsort(sched[:, 0], kind="stable")]


def gains_at(schedule: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """(n, 3): the gains in force at each time (a change at t applies from the tick at t on)."""
    i = np.searchsorted(schedule[:, 0], np.asarray(t_s) + 1e-9, side="right") - 1
    return schedule[np.maximum(i, 0), 1:]


def with_gains(rows: np.ndarray, schedule: np.ndarray) -> np.ndarray:
    """A block of sample rows (t_s first) with kp, kd, ki appended."""
    return np.hstack([rows, gains_at(schedule, rows[:, 0])])


def write_result_dir(
    out_dir: Path, cfg: ExperimentConfig, columns: tuple[str, ...], rows: np.ndarray, summary: dict[str, Any]
) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {
        "data.csv": csv_text(columns, rows),
        "config.toml": config_toml(cfg),
        "summary.json": json.dumps(summary, indent=2),
    }
    paths = []
    for name, text in files.items():
        path = out_dir / name
        path.write_text(text)
        paths.append(path)
    return paths
