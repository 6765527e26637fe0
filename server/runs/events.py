"""A run's events in words and on its time axis, for the workspace, the report and the MCAP log.

Events are stored as (t_s or None, wall, kind, detail) by the rig service and the web process's
audit (server.runs.storage). Operator actions carry no run time; their time on the run's axis is
their wall-clock offset from the run's `start` event (marked `estimated`).
"""

from __future__ import annotations

import time
from typing import Any

from server.runs.stop_document import stop_from_legacy

# what the workspace marks on the time axis, by category
TRIP, GAIN, STOP, VALVE_TEST, OTHER = "trip", "gain change", "stop", "valve test", "other"
GAIN_KINDS = ("set_gains",)  # the rig service logs each change with the run time it took effect


def wall_seconds(wall: str) -> float | None:
    try:
        head, _, ms = wall.partition(".")
        return time.mktime(time.strptime(head, "%Y-%m-%dT%H:%M:%S")) + (int(ms) / 1000 if ms else 0.0)
    except (ValueError, OverflowError):
        return None


def _value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, list) and len(v) == 2:
        return f"{_value(v[0])} -> {_value(v[1])}"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_value(x)}" for k, x in v.items()) or "none"
    return str(v)


def _rest(detail: dict[str, Any], skip: tuple[str, ...] = ()) -> str:
    parts = [f"{k.replace('_', ' ')} {_value(v)}" for k, v in detail.items() if k not in skip]
    return "; ".join(parts)


def _gains(d: dict[str, Any]) -> str:
    return ", ".join(f"{k} {_value(d[k])}" for k in ("kp", "kd", "ki") if k in d)


def describe(kind: str, detail: dict[str, Any]) -> str:
    """One sentence for one event."""
    d = detail or {}
    if kind == "start":
        ticks, period = d.get("ticks"), d.get("period_s")
        return f"run started: {ticks} ticks of {period * 1e3:g} ms" if ticks and period else "run started"
    if kind == "trip":
        extra = _rest(d, ("reason",))
        return f"interlock trip: {d.get('reason', 'unknown cause')}" + (f" ({extra})" if extra else "")
    if kind == "estop":
        return f"emergency stop by {d.get('source', 'unknown')}"
    if kind == "operator_stop":
        return "stopped by the operator"
    if kind == "shutdown":
        return f"service shut down ({d.get('reason', 'signal')}): run ended"
    if kind == "aborted":
        return f"aborted: {d.get('reason', 'unknown cause')}"
    if kind == "error":
        return f"error: {d.get('error', _rest(d))}"
    if kind == "reset":
        return "interlock reset"
    if kind in GAIN_KINDS:
        return f"gains changed to {_gains(d)}"
    if kind in ("valve_test", "leak_test"):
        name = "valve test" if kind == "valve_test" else "leak test"
        verdict = {True: "pass", False: "FAIL"}.get(d.get("pass"), "")
        return f"{name}: {_rest(d, ('pass',))}" + (f": {verdict}" if verdict else "")
    if kind == "audit":
        return _audit(d)
    return f"{kind.replace('_', ' ')}" + (f": {_rest(d)}" if d else "")


def _audit(d: dict[str, Any]) -> str:
    action, who = d.get("action", "action"), d.get("who", "someone")
    if action == "start_run":
        over = d.get("overrides") or {}
        return f"run started by {who}" + (f" (overrides: {_flat(over)})" if over else "")
    if action == "stop_run":
        return f"stop requested by {who}"
    if action == "set_gains":
        return f"gains set by {who} to {_gains(d)}"
    if action in ("config_patch", "config_put"):
        changes = d.get("changed") or {}
        return f"configuration changed by {who}: " + "; ".join(f"{k} {_value(v)}" for k, v in changes.items())
    if action == "lease_takeover":
        return f"control taken over by {who} from {d.get('previous_holder', '?')}"
    if action == "reset":
        return f"reset by {who}"
    if action == "valve_test":
        return f"valve test by {who}: {_rest(d, ('action', 'who'))}"
    return f"{action.replace('_', ' ')} by {who}" + (f": {_rest(d, ('action', 'who'))}" if len(d) > 2 else "")


def _flat(d: dict[str, Any], prefix: str = "") -> str:
    parts = []
    for k, v in d.items():
        if isinstance(v, dict):
            parts.append(_flat(v, f"{prefix}{k}."))
        else:
            parts.append(f"{prefix}{k} = {_value(v)}")
    return ", ".join(p for p in parts if p)


def category(kind: str, detail: dict[str, Any]) -> str:
    action = (detail or {}).get("action") if kind == "audit" else None
    if kind in ("trip", "estop", "aborted", "error"):
        return TRIP
    if kind in GAIN_KINDS or action == "set_gains":
        return GAIN
    if kind in ("operator_stop", "shutdown") or action == "stop_run":
        return STOP
    if kind in ("valve_test", "leak_test") or action == "valve_test":
        return VALVE_TEST
    return OTHER


def run_times(events: list[dict[str, Any]]) -> list[tuple[float | None, bool]]:
    """(t_s, estimated) of each event: its stored run time, else its wall-clock offset from the
    run's `start` event, else None."""
    start_wall = next((wall_seconds(e["wall"]) for e in events if e["kind"] == "start" and e.get("t_s") is not None), None)
    out: list[tuple[float | None, bool]] = []
    for e in events:
        t, estimated = e.get("t_s"), False
        if t is None and start_wall is not None:
            w = wall_seconds(e.get("wall") or "")
            if w is not None:
                t, estimated = round(max(0.0, w - start_wall), 3), True
        out.append((t, estimated))
    return out


def _by_time(items: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return sorted(items, key=lambda e: (e["t_s"] is None, e["t_s"] or 0.0))


def timeline(events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each event with `t_s` on the run's axis, `estimated`, `category` and `text`, sorted by
    time (events with no time at all last)."""
    return _by_time([
        {"t_s": t, "estimated": est, "wall": e.get("wall"), "kind": e["kind"],
         "category": category(e["kind"], e.get("detail") or {}), "text": describe(e["kind"], e.get("detail") or {})}
        for e, (t, est) in zip(events, run_times(events), strict=True)
    ])


def outcome(status: str, stop: dict[str, Any] | None, events: list[dict[str, Any]]) -> str:
    """completed / stopped / aborted (cause) / failed (error) / queued / running, from the run's
    stop document (one derived from the status for a run stored without one), in words from its events."""
    stop = stop or stop_from_legacy(status, None)
    if stop is None:
        return status
    if stop["exit_status"] in ("completed", "stopped"):
        return stop["exit_status"]
    if stop["exit_status"] == "aborted":
        cause = next((e for e in events if e["kind"] in ("trip", "estop", "aborted", "shutdown")), None)
        return f"aborted ({describe(cause['kind'], cause.get('detail') or {})})" if cause else f"aborted ({stop['reason']})"
    if status == "failed":
        err = next((e for e in events if e["kind"] == "error"), None)
        return f"failed ({describe('error', err.get('detail') or {})})" if err else "failed"
    return status
