"""`ppam run`, `ppam valve-test`, `ppam leak-test`, `ppam calibrate`: the rig from the command
line, no web UI.

They drive a RigService in this process (the same loop, interlocks and store that the
rig process runs under `ppam serve`). Data goes to --data, else $PPAM_DATA, else ./data.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from pydantic import ValidationError

from hardware.calibration import DEFAULT_PRESSURES_BAR_ABS
from ppam_core.config import ConfigError
from ppam_core.signals import SIGNAL_KINDS
from server.cli.common import _config, _data_dir, _print, _rig_errors, _rig_options, _service
from server.control.plans import LeakTestPlan, ValveTestPlan

LOOP_KEYS = ("timing", "period_s", "ticks", "missed", "jitter_p99_s", "jitter_max_s", "compute_p50_s", "compute_p99_s",
             "kernel_calls_per_tick", "driver_calls_per_tick",
             "scheduler", "cpu_latency_us")


def cmd_run(args: argparse.Namespace) -> int:
    from server.control.procedures import PROCEDURES
    from server.runs.tables import energy_table, loop_line

    procedure = getattr(args, "procedure", None)
    cfg = _config(args) if procedure is None else _procedure_config(args, PROCEDURES[procedure][0])
    svc = _service(args)
    try:
        run_id = svc.start_run(cfg)
        # no wall-clock limit: the run ends by itself (its duration, a trip, the watchdog), and a
        # first run on an empty JIT cache compiles for a while before it starts on a busy host
        rec = svc.wait_run(run_id)
    finally:
        svc.shutdown()
    summary = rec["summary"] or {}
    doc = {k: summary[k] for k in ("energy", "tracking", "ps") if k in summary}
    doc["loop"] = {k: rec["loop"][k] for k in LOOP_KEYS if k in rec["loop"]} if rec["loop"] else None
    doc["run_id"] = run_id
    doc["status"] = rec["status"]
    loop = doc["loop"] or {}
    text = (energy_table(doc) + "\n" if doc.get("energy") else "") + f"run {run_id}: {rec['status']}; " + loop_line(loop)
    _print(args, doc, text)
    return 0 if rec["status"] == "done" else 1


def _procedure_config(args: argparse.Namespace, preset: dict):
    """The procedure's settings under the user's: --config file, then --set, win over the preset."""
    from ppam_core.config import build_config, parse_set, parse_toml, read_toml_text

    layers = []
    if args.config is not None:
        source = f"--config {args.config}"
        layers.append(parse_toml(read_toml_text(args.config, source), source))
    return build_config(preset, layers + [parse_set(s) for s in args.set])


def _plan(model: type, what: str, **fields: Any) -> Any:
    """A procedure plan from the command line, or a configuration error naming each bad field."""
    try:
        return model(**fields)
    except ValidationError as exc:
        raise ConfigError([f"{what} {'.'.join(map(str, e['loc']))} = {e.get('input')!r}: {e['msg']}"
                           for e in exc.errors()]) from None


def _procedure(args: argparse.Namespace, what: str, call: Callable[[Any], dict], text_of: Callable[[dict], str]) -> int:
    """Run a valve or leak test on this command's own rig service and print its verdict: a
    refusal (busy, limits, a trip during the test) is one line and exit status 3."""
    from server.control.errors import ProcedureRefused, ProcedureTripped, Refused

    svc = _service(args)
    try:
        result = call(svc)
    except (Refused, ProcedureRefused, ProcedureTripped) as exc:
        print(f"ppam: {what} refused: {exc}", file=sys.stderr)
        return 3
    finally:
        svc.shutdown()
    doc = {k: v for k, v in result.items() if k != "samples"}
    _print(args, doc, text_of(doc) + ": " + ("PASS" if doc["pass"] else "FAIL"))
    return 0 if doc["pass"] else 1


def cmd_valve_test(args: argparse.Namespace) -> int:

    cfg = _config(args)
    plan = _plan(ValveTestPlan, "valve test", muscle=args.muscle, signal=args.signal, pulses=args.pulses,
                 pulse_s=args.pulse_ms * 1e-3, gap_s=args.gap_ms * 1e-3, start_bar_abs=args.start_bar_abs,
                 tolerance=args.tolerance)
    from ppam_core.identification.valve_verdict import conductance_line
    from server.runs.identification_records import valve_test_conductance

    def test(svc: Any) -> dict:
        result = svc.valve_test(plan.muscle, plan.signal, config=cfg,
                                **plan.model_dump(exclude={"muscle", "signal"}, exclude_none=True))
        return {**result, "conductance": valve_test_conductance(_data_dir(args), result)}

    return _procedure(args, "valve test", test, lambda doc: (
        f"muscle {args.muscle} {args.signal}: measured {doc['pressure_slope_bar_s']:.3f} bar/s, expected "
        f"{doc['expected_slope_bar_s']:.3f} bar/s (ratio {doc['ratio']:.3f}, tolerance {doc['tolerance']:g})\n"
        + conductance_line(doc["conductance"]) + f"\nrun {doc['run_id']} (ppam identify --run {doc['run_id']})"))


def cmd_leak_test(args: argparse.Namespace) -> int:

    cfg = _config(args)
    plan = _plan(LeakTestPlan, "leak test", muscle=args.muscle, fill_bar_abs=args.fill_bar_abs, hold_s=args.hold_s,
                 tolerance_bar_s=args.tolerance_bar_s)
    # config: the polytropic exponent and geometry of P (V/V0)^n
    return _procedure(args, "leak test", lambda svc: svc.leak_test(config=cfg, timeout=plan.hold_s + 30.0,
                                                                   **plan.model_dump()),
        lambda doc: f"muscle {plan.muscle} closed at {plan.fill_bar_abs:g} bar abs for {plan.hold_s:g} s: pressure "
                    f"slope {doc['pressure_slope_bar_s'] * 1e3:+.2f} mbar/s "
                    f"(tolerance -{doc['tolerance_bar_s'] * 1e3:g} mbar/s)")


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Each known pressure held (the simulated rig's regulator, or the operator on the reference
    gauge), the channels' mean volts read on the rig service's executor, then the linear fits."""
    pressures = [float(x) for x in args.pressures.split(",") if x.strip()]
    if args.samples < 1:
        raise ConfigError([f"calibrate: --samples {args.samples}: must be >= 1"])
    svc = _service(args)
    try:
        volts = []
        for p in pressures:
            if args.backend != "sim":
                input(f"Set both muscles to {p:g} bar abs on the reference gauge, then press Enter: ")
            volts.append(svc.calibration_point(p, samples=args.samples)["volts"])
        doc = svc.store_calibration(pressures, volts)
    except ValueError as exc:
        raise ConfigError([f"calibrate: {exc}"]) from None
    finally:
        svc.shutdown()
    lines = [f"calibration written to {doc['path']}"] + [
        f"  muscle {name[-1]}: V = {c['offset_v']:.4f} V + {c['sensitivity_v_per_bar']:.4f} V/bar * p; "
        f"max residual {c['max_abs_residual_bar'] * 1e3:.1f} mbar" for name, c in doc["channels"].items()]
    _print(args, doc, "\n".join(lines))
    return 0


def register(sub, common) -> None:
    p = sub.add_parser("run", help="run one experiment through the real-time loop (no web UI)")
    common(p)
    _rig_options(p)
    p.set_defaults(func=_rig_errors(cmd_run))

    from server.control.procedures import PROCEDURES

    p = sub.add_parser(
        "procedure", help="record an identification procedure on the rig (then: ppam identify --run ID)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Record a run that gives ppam identify well-conditioned data:\n" + "\n".join(
            f"  {name}: {text}" for name, (_, text) in PROCEDURES.items())
        + "\nValve tests of single valves: ppam valve-test.")
    common(p)
    _rig_options(p)
    p.add_argument("procedure", choices=tuple(PROCEDURES), help="which procedure")
    p.set_defaults(func=_rig_errors(cmd_run))

    p = sub.add_parser("valve-test", help="pulse one valve signal and compare the pressure slope with ISO 6358")
    common(p)
    _rig_options(p)
    p.add_argument("--muscle", type=int, choices=(1, 2), required=True)
    p.add_argument("--signal", choices=SIGNAL_KINDS, required=True)
    f = ValveTestPlan.model_fields
    p.add_argument("--pulses", type=int, default=f["pulses"].default, help=f["pulses"].description)
    p.add_argument("--pulse-ms", type=float, default=f["pulse_s"].default * 1e3, help="valve open time per pulse (ms)")
    p.add_argument("--gap-ms", type=float, default=f["gap_s"].default * 1e3, help="closed time between pulses (ms)")
    p.add_argument("--start-bar-abs", type=float, default=None, help=f["start_bar_abs"].description)
    p.add_argument("--tolerance", type=float, default=f["tolerance"].default, help=f["tolerance"].description)
    p.set_defaults(func=_rig_errors(cmd_valve_test))

    p = sub.add_parser("leak-test", help="fill both muscles, close every valve, judge one muscle's pressure slope")
    common(p)
    _rig_options(p)
    p.add_argument("--muscle", type=int, choices=(1, 2), required=True)
    f = LeakTestPlan.model_fields
    p.add_argument("--fill-bar-abs", type=float, default=f["fill_bar_abs"].default, help=f["fill_bar_abs"].description)
    p.add_argument("--hold-s", type=float, default=f["hold_s"].default, help=f["hold_s"].description)
    p.add_argument("--tolerance-bar-s", type=float, default=f["tolerance_bar_s"].default,
                   help=f["tolerance_bar_s"].description)
    p.set_defaults(func=_rig_errors(cmd_leak_test))

    p = sub.add_parser("calibrate", help="fit each pressure channel's volts against known pressures")
    common(p)
    _rig_options(p)
    p.add_argument("--pressures", default=",".join(f"{p:g}" for p in DEFAULT_PRESSURES_BAR_ABS),
                   help="known pressures, bar abs")
    p.add_argument("--samples", type=int, default=100, help="readings averaged per pressure")
    p.set_defaults(func=_rig_errors(cmd_calibrate))
