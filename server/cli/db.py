"""`ppam db check|recover --data DIR`: the integrity of runs.sqlite, and recovery of what reads."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def cmd_db(args: argparse.Namespace) -> int:
    from server.cli.common import data_dir as resolve_data_dir
    from server.runs.storage import DB_FILE, check_database, damaged_message

    data_dir = resolve_data_dir(args.data)
    path = data_dir / DB_FILE
    if args.action == "check":
        problems = check_database(path)
        doc = {"database": str(path), "exists": path.exists(), "ok": not problems, "problems": problems}
        text = f"{path}: ok" if not problems else damaged_message(path, problems, refused=False)
        print(json.dumps(doc) if args.json else text)
        return 0 if not problems else 1
    from server.datadir import claim_data_dir
    from server.runs.recovery import recover_database

    with claim_data_dir(data_dir):  # nobody else may have the file open while it is moved
        doc = recover_database(data_dir)
    text = (f"moved the damaged file to {doc['damaged']}; {doc['database']} rebuilt with "
            f"{len(doc['runs_recovered'])} of {doc['runs_listed']} runs listed "
            f"(unreadable: {doc['runs_unreadable'] or 'none'}) and {doc['rig_events_recovered']} rig-level events")
    print(json.dumps(doc) if args.json else text)
    return 0


def register(sub, common) -> None:
    p = sub.add_parser("db", help="check runs.sqlite (PRAGMA quick_check) or recover what still reads")
    p.add_argument("action", choices=("check", "recover"))
    p.add_argument("--data", type=Path, default=None, help="data directory (default $PPAM_DATA or ./data)")
    p.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    p.set_defaults(func=cmd_db)
