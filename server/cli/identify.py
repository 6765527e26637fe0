"""`ppam identify`: estimate model parameters from recorded runs (or CSV files) by replaying
their valve commands through the plant (ppam_core.identification)."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ppam_core.config import ConfigError, ExperimentConfig

if TYPE_CHECKING:  # the record module pulls in numba: `ppam --help` and `ppam serve` do not need it
    from ppam_core.identification.record import Record


def parse_bounds(text: str) -> tuple[str, tuple[float, float]]:
    key, sep, rng = text.partition("=")
    lo, sep2, hi = rng.partition(":")
    try:
        if not sep or not sep2:
            raise ValueError
        return key.strip(), (float(lo), float(hi))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected KEY=LO:HI, got '{text}'") from None


def _csv_records(args: argparse.Namespace, cfg: ExperimentConfig, needs: tuple[str, ...]) -> list[Record]:
    from ppam_core.identification.record import record_from_columns
    from server.runs.export import csv_column_names

    records = []
    for path in args.csv:
        try:
            with path.open(newline="") as f:
                reader = csv.reader(f)
                header = csv_column_names(next(reader, []))
                rows = np.array([[float(x) for x in row] for row in reader if row], dtype=np.float64)
        except OSError as exc:
            raise ConfigError([f"--csv {path}: {exc.strerror}"]) from None
        except ValueError as exc:
            raise ConfigError([f"--csv {path}: not a numeric table ({exc})"]) from None
        if rows.ndim != 2 or rows.shape[0] == 0 or rows.shape[1] != len(header):
            raise ConfigError([f"--csv {path}: expected a header row and rows of {len(header)} numbers"])
        records.append(record_from_columns(str(path), header, rows, cfg, needs))
    return records


def _progress() -> tuple[Callable[[int, int], None], Callable[[], None]]:
    """A tqdm bar on stderr, shown from the fit's first report (not before a refused input's message)."""
    from tqdm import tqdm

    bars: list[tqdm] = []

    def update(n: int, _total: int) -> None:
        if not bars:
            bars.append(tqdm(desc="identify", unit="replay", file=sys.stderr, dynamic_ncols=True))
        bars[0].update(n)

    return update, lambda: [b.close() for b in bars]


def cmd_identify(args: argparse.Namespace) -> int:
    from server.cli.common import _config
    from server.cli.executors import open_executor
    from server.runs.identification_job import NEEDS, IdentificationRequest, identify_records, identify_runs

    request = IdentificationRequest.parse(args.params, args.bounds)
    if bool(args.run) == bool(args.csv):
        raise ConfigError(["give --run ID (recorded runs) or --csv FILE, not both and not neither"])
    update, close = _progress()
    try:
        with open_executor(args.workers, args.dask) as executor:
            if args.run:
                from server.cli.common import _data_dir

                done = identify_runs(_data_dir(args), args.run, request, executor, update, args.set,
                                     _config(args) if args.config is not None else None)
                base, records, result = done.base, done.records, done.result
            else:
                base = _config(args)
                records = _csv_records(args, base, NEEDS)
                result = identify_records(records, request, base, executor, update)
    finally:
        close()
    doc = result.as_dict()
    if args.out is not None:
        from server.studies.identification_output import write_identification

        write_identification(args.out, base, records, result)
    if args.json:
        print(json.dumps(doc))
    else:
        from server.studies.identification_output import markdown

        print(markdown(result))
    return 0


def register(sub: argparse._SubParsersAction, common: Callable[[argparse.ArgumentParser], None]) -> None:
    from ppam_core.identification.menu import menu_text

    p = sub.add_parser(
        "identify", help="estimate model parameters from recorded runs (replay + least squares)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Replay the recorded valve commands through the plant and fit the model to the measured "
                    "angle and pressures.\n\nIdentifiable parameters (--params KEY,KEY,...; default bounds):\n"
                    + menu_text())
    common(p)
    p.add_argument("--run", type=int, action="append", default=[], metavar="ID", help="a recorded run (repeatable)")
    p.add_argument("--data", type=Path, default=None, help="data directory of the runs (default $PPAM_DATA or ./data)")
    p.add_argument("--csv", type=Path, action="append", default=[], metavar="FILE",
                   help="a data.csv (ppam simulate --out, or a run's export); the model from --config/--set")
    p.add_argument("--params", required=True, metavar="KEY,KEY,...", help="the parameters to estimate")
    p.add_argument("--bounds", type=parse_bounds, action="append", default=[], metavar="KEY=LO:HI",
                   help="search bounds of one parameter (must contain its nominal value)")
    p.add_argument("--out", type=Path, help="write identified.toml, identification.json, .md and figures here")
    p.add_argument("--workers", type=int, help="worker processes (default: all cores; 1 = in this process)")
    p.add_argument("--dask", metavar="ADDRESS", help="run the replays on a Dask scheduler")
    p.set_defaults(func=cmd_identify)
