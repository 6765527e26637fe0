"""`ppam series`: a series of runs on the rig (docs/series.md) — a grid of settings or a tune of
one key — in this process, like `ppam run`. Ctrl-C or SIGTERM ends the current run `stopped`
and the series `stopped`; `ppam series --resume ID` continues it."""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

from ppam_core.config import ConfigError, parse_set
from server.cli.common import _config, _data_dir, _print, _rig_errors, _rig_options, _service
from server.series.plan import OBJECTIVE_UNITS, OBJECTIVES, parse_grid, parse_tune

SERIES_SET_KEYS = ("rest_s", "settle_deg")  # --set series.KEY=V: the plan's, not a run's


def _plan_body(args: argparse.Namespace) -> dict[str, Any]:
    sets, plan_sets = [], {}
    for assignment in args.set:
        tree = parse_set(assignment)
        if set(tree) == {"series"}:
            unknown = sorted(set(tree["series"]) - set(SERIES_SET_KEYS))
            if unknown:
                raise ConfigError([f"unknown key 'series.{unknown[0]}': the series keys are "
                                   + ", ".join(f"series.{k}" for k in SERIES_SET_KEYS)])
            plan_sets.update(tree["series"])
        else:
            sets.append(assignment)
    args.set = sets
    cfg = _config(args)
    if not args.grid and not args.tune:
        raise ConfigError(["ppam series needs --grid KEY=... or --tune KEY=LO:HI (or --resume ID)"])
    if len(args.tune) > 1:
        raise ConfigError([f"--tune searches one key, got {len(args.tune)}"])
    body: dict[str, Any] = {
        "kind": "tune" if args.tune else "grid", "grid": dict(parse_grid(g) for g in args.grid),
        "repeat": args.repeat, "objective": args.objective, "config": cfg.model_dump(mode="json"),
        "rest_s": args.rest_s, "settle_deg": args.settle_deg, "max_runs": args.max_runs,
        **({"tracking_max_deg": args.tracking_max_deg} if args.tracking_max_deg is not None else {}),
        **plan_sets,
    }
    if args.tune:
        key, bounds = parse_tune(args.tune[0])
        body["tune"] = {key: list(bounds)}
    return {k: v for k, v in body.items() if v is not None}


def _text(doc: dict[str, Any]) -> str:
    unit = OBJECTIVE_UNITS[doc["objective"]]
    lines = [f"series {doc['series_id']}: {doc['status']}, {doc['n_runs']} runs"
             + (f" ({doc['cause']['reason']}: {doc['cause'].get('detail', '')})" if doc.get("cause") else "")]
    for r in doc["runs"]:
        values = ", ".join(f"{k}={v:g}" for k, v in r["values"].items())
        obj = "—" if r["objective"] is None else f"{r['objective']:.3f} {unit}"
        lines.append(f"  run {r['run_id']:>4} #{r['index']:<3} {values}: {obj}" + ("" if r["counted"] else " (not counted)"))
    opt = doc.get("optimum")
    if opt:
        values = ", ".join(f"{k}={v:g}" for k, v in opt["values"].items())
        unc = {k: v for k, v in opt.get("uncertainty", {}).items() if k != "objective"}
        lines.append(f"optimum: {values} (± {', '.join(f'{v:g}' for v in unc.values())}): "
                     f"{opt['objective']:.3f} {unit} per period")
    if doc["status"] == "stopped":
        lines.append(f"resume with: ppam series --resume {doc['series_id']}")
    return "\n".join(lines)


def cmd_series(args: argparse.Namespace) -> int:
    from server.control.errors import Refused
    from server.series.document import series_document
    from server.series.plan import plan_from_body

    plan = None if args.resume is not None else plan_from_body(_plan_body(args), {})  # bad input: exit 2, no rig
    svc = _service(args)
    previous: dict[int, Any] = {}

    def end(signum: int, _frame: Any) -> None:
        svc.end_series("stopped")

    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, end)
        try:
            series_id = svc.resume_series(args.resume) if plan is None else svc.start_series(plan)
        except Refused as exc:
            print(f"ppam series: refused: {exc}", file=sys.stderr)
            return 3
        svc.wait_series(series_id)  # Ctrl-C and SIGTERM run their handler meanwhile
        w = svc.writer
        doc = series_document(w.call("get_series", series_id), w.call("series_runs", series_id),
                              w.call("series_run_times", series_id))
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        svc.shutdown()
    if args.out is not None:
        _write_result(args, doc)
    _print(args, doc, _text(doc))
    return 0 if doc["status"] == "done" else 1


def _write_result(args: argparse.Namespace, doc: dict[str, Any]) -> None:
    from server.runs.storage import RunStore
    from server.series.plan import SeriesPlan
    from server.series.result import add_offline, curves_of, result_document, write_result_dir

    store = RunStore.in_dir(_data_dir(args), readonly=True)
    try:
        rec = store.get_series(doc["series_id"])
        runs = store.series_runs(doc["series_id"])
    finally:
        store.close()
    plan = SeriesPlan.model_validate(rec.plan)
    curves = curves_of(plan, runs)
    add_offline(curves, plan)
    write_result_dir(args.out, result_document(rec, plan, runs, curves))


def register(sub, common) -> None:
    from pathlib import Path

    p = sub.add_parser("series", help="a series of runs on the rig: a grid of settings or a tune of one key",
                       description=__doc__)
    common(p)
    _rig_options(p)
    p.add_argument("--grid", action="append", default=[], metavar="KEY=LO:HI:STEP|KEY=v1,v2,...",
                   help="a varied key (repeatable: the runs are the product of the grids)")
    p.add_argument("--repeat", type=int, default=1, help="runs per grid point (default 1)")
    p.add_argument("--tune", action="append", default=[], metavar="KEY=LO:HI",
                   help="search KEY over [LO, HI] for the least objective (per point of the --grid keys)")
    p.add_argument("--objective", choices=OBJECTIVES, default="exergy_in_j",
                   help="per period over the run's energy window (default exergy_in_j)")
    p.add_argument("--tracking-max-deg", type=float, default=None, help="tune: RMS tracking error at most this")
    p.add_argument("--max-runs", type=int, default=12, help="tune: runs per search at most (default 12)")
    p.add_argument("--rest-s", type=float, default=None, help="rest before each run at most this long (default 60 s)")
    p.add_argument("--settle-deg", type=float, default=None,
                   help="still: the angle's swing over 0.5 s at most this (default 2 deg)")
    p.add_argument("--resume", type=int, default=None, metavar="ID", help="continue the stopped series ID")
    p.add_argument("--out", type=Path, default=None, help="write result.json, .csv, .md and .png here")
    p.set_defaults(func=_rig_errors(cmd_series))
