"""`ppam rig-check`: the bring-up check of a new rig (server/control/rig_check.py) from the
command line. On the card (`--backend nidaq`) it first checks the device against the channel
map (hardware/device_check.py) and stops there, before opening anything, when that fails.
It reads every channel, asks before each step that needs a hand or opens a
valve (`--yes` answers every question: scripts and the simulated rig, which then swings its
pendulum itself), prints the pass/fail table and stores it as a `rig_check` event in the data
directory's runs.sqlite. Exit status 0 when every check passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys

from server.cli.common import _print, _rig_errors, _rig_options, _service


def _ask(prompt: str) -> bool:
    """The operator's yes (prompts on stderr: stdout is the table or the JSON document)."""
    sys.stderr.write(f"{prompt}\n  Go ahead? [y/N] ")
    sys.stderr.flush()
    return sys.stdin.readline().strip().lower() in ("y", "yes")


def table(doc: dict, backend: str) -> str:
    width = max(len(c["name"]) for c in doc["checks"])
    lines = [f"rig check ({backend}): {'PASS' if doc['pass'] else 'FAIL'}"]
    lines += [f"  {'PASS' if c['pass'] else 'FAIL'}  {c['name']:<{width}}  {c['detail']}" for c in doc["checks"]]
    return "\n".join(lines)


def device_rows(args: argparse.Namespace) -> list[dict]:
    """The card against the channel map (no task opened)."""
    from hardware.channel_map import DEFAULT_MAP, load_channel_map
    from hardware.device_check import check_device
    from hardware.nidaq_rig import import_nidaqmx

    return check_device(load_channel_map(args.channel_map or DEFAULT_MAP), import_nidaqmx())


def cmd_rig_check(args: argparse.Namespace) -> int:
    from server.cli.common import _config
    from server.control.rig_check_plan import steps

    cfg = _config(args)
    checks: list[dict] = device_rows(args) if args.backend == "nidaq" else []
    if not all(c["pass"] for c in checks):
        doc = {"pass": False, "checks": checks}
        _print(args, doc, table(doc, args.backend) + "\n  (the device does not match the channel map: no step was run)")
        return 1
    svc = _service(args)
    timed: list[dict] = []  # each step's stored run and its loop summary (ticks, missed, jitter, compute)
    try:
        for step in steps(args.swing_deg, args.record_s):
            if step.needs_confirmation and not args.yes and not _ask(step.prompt):
                checks.append({"name": step.signal or "encoder swing", "pass": False, "detail": "skipped by the operator"})
                continue
            checks += svc.rig_check(step.kind, step.signal, swing_deg=args.swing_deg, record_s=args.record_s, config=cfg)
            (stored,) = svc.writer.call("list_runs", 1)  # the step's ticks, just stored as a run of its kind
            timed.append({"step": step.kind, "signal": step.signal, "run_id": stored.id, "loop": stored.loop})
        doc = svc.record_rig_check(checks)
    finally:
        svc.shutdown()
    doc = {**doc, "steps": timed}
    _print(args, doc, table(doc, args.backend))
    return 0 if doc["pass"] else 1


def register(sub, common) -> None:
    p = sub.add_parser("rig-check", help="bring-up check of a new rig: channels, encoder swing, every valve")
    common(p)
    _rig_options(p)
    p.add_argument("--yes", action="store_true", help="answer every confirmation (scripts; the simulated rig swings itself)")
    p.add_argument("--swing-deg", type=float, default=20.0, help="the mark the pendulum is moved to by hand, 5-35 deg")
    p.add_argument("--record-s", type=float, default=6.0, help="how long the swing is recorded, 1-30 s")
    p.set_defaults(func=_rig_errors(cmd_rig_check))
