"""The `ppam` command line. It wires configuration to ppam_core, hardware and the server."""

from __future__ import annotations

import argparse
import gc
import os
import sys
from pathlib import Path

from hardware.owner_lock import InUse
from ppam_core.config import ConfigError
from server.cli.common import _config, _print
from server.cli.executors import WorkerCrashed
from server.datadir import StartRefused


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="experiment configuration (TOML)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON document on stdout")


def cmd_simulate(args: argparse.Namespace) -> int:
    from ppam_core.records import COLUMNS
    from ppam_core.simulate import simulate
    from server.runs.tables import energy_table

    cfg = _config(args)
    result = simulate(cfg)
    summary = result.summary()
    if args.out is not None:
        from server.runs.export import write_result_dir

        write_result_dir(args.out, cfg, COLUMNS, result.records, summary)
    for warning in summary["warnings"]:
        print(f"ppam: warning: {warning}", file=sys.stderr)
    _print(args, summary, energy_table(summary))
    return 0


def cmd_stiffness(args: argparse.Namespace) -> int:
    from ppam_core.params import calculated_ps_for

    cfg = _config(args)
    ps = calculated_ps_for(cfg)
    _print(args, {"ps_nm": ps}, f"Calculated stiffness parameter p_s (3.13): {ps:.2f} Nm")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ppam", description="PPAM Lab: pendulum simulator, rig controller and dashboard")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="simulate one experiment offline and print its energy table")
    _common(p)
    p.add_argument("--out", type=Path, help="write data.csv, config.toml and summary.json here")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("stiffness", help="the calculated constant p_s (SPEC section 8) for the trajectory")
    _common(p)
    p.set_defaults(func=cmd_stiffness)

    for register in _extensions():
        register(sub, _common)
    return parser


def _extensions() -> list:
    """Commands that live in their own modules (each imports its heavy parts only when run)."""
    from server.cli.db import register as db
    from server.cli.identify import register as identify
    from server.cli.rig import register as rig
    from server.cli.rig_check import register as rig_check
    from server.cli.series import register as series
    from server.cli.serve import register as serve
    from server.cli.study import register as study

    return [study, rig, series, rig_check, serve, db, identify]


def main(argv: list[str] | None = None) -> int:
    try:
        return _run(argv)
    finally:
        # The interpreter's last collections would walk every object numba, pydantic and the
        # rest allocated (~160 000: ~0.3 s of CPU at each exit); frozen, they are skipped.
        # atexit handlers and refcount finalizers still run.
        gc.freeze()


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        for problem in exc.problems:
            print(f"ppam: configuration error: {problem}", file=sys.stderr)
        return 2
    except (StartRefused, InUse) as exc:  # data directory in use or damaged, bad config.toml, device taken
        print(f"ppam: {exc}", file=sys.stderr)
        return 2
    except WorkerCrashed as exc:  # the batch is lost, nothing was written: say which worker, and how
        print(f"ppam {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except (ValueError, OSError) as exc:
        # Bad input from the environment or the file system: one line, not a traceback.
        if os.environ.get("PPAM_DEBUG"):
            raise
        print(f"ppam {args.command}: error: {exc}", file=sys.stderr)
        return 2
