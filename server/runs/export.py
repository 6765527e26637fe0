"""Writing runs and simulations to files: CSV time series, the resolved config as TOML, JSON."""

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


def config_toml(cfg: ExperimentConfig) -> str:
    return tomli_w.dumps(cfg.model_dump(exclude_none=True))


PIECE_CHARS = 256 * 1024  # a streamed CSV piece: small next to the web process, large for the network


def csv_chunks(columns: tuple[str, ...] | list[str], batches: Iterable[np.ndarray]) -> Iterator[str]:
    """The CSV text (header, then one line per row, 9 significant digits) in pieces of about
    PIECE_CHARS: a streamed download holds one batch of rows and one piece, not the run."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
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
