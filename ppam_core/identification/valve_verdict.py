"""How a valve's fitted conductance is judged against its nominal (ppam_core/identification/valve.py
fits it; the HTTP answer documents these verdicts without importing the fit)."""

from __future__ import annotations

import math
from typing import Any

from ppam_core.signals import signal_index

C_TOLERANCE = 0.10  # |fitted / nominal - 1| within this: the valve is as configured
BLOCKED_BELOW = 0.25  # fitted / nominal below this: (nearly) blocked, not merely weak
# Search bounds of the factor: down to almost shut (a blocked valve must not sit on a bound far
# above its value) and up to the schema's 2.
SCALE_BOUNDS = (0.02, 2.0)
# the fit's verdicts, and "not fitted": the test stored no record long enough to fit (the server's)
VERDICTS = ("within tolerance", "weak", "blocked", "above nominal", "not identifiable", "not fitted")


def valve_scale_key(muscle: int, signal: str) -> str:
    return f"model.pneumatics.valve_c_scale[{signal_index(muscle, signal)}]"


def verdict(ratio: float, identifiable: bool, tolerance: float = C_TOLERANCE) -> str:
    if not identifiable or not math.isfinite(ratio):
        return "not identifiable"
    if ratio < BLOCKED_BELOW:
        return "blocked"
    if ratio < 1.0 - tolerance:
        return "weak"
    if ratio > 1.0 + tolerance:
        return "above nominal"
    return "within tolerance"


def conductance_line(c: dict[str, Any]) -> str:
    """One line of a fitted conductance (ValveConductance.as_dict) for the CLI and the Valve Test tab."""
    if c.get("c_std_l_min_bar") is None:
        return f"conductance not fitted: {c.get('note') or c['verdict']}"
    err = c.get("stderr_std_l_min_bar")
    pm = f" ± {err:.2f}" if err is not None else " (± undetermined)"
    return (f"conductance fitted from the pulse: C = {c['c_std_l_min_bar']:.2f}{pm} Std.l/min/bar per valve, nominal "
            f"{c['nominal_c_std_l_min_bar']:.2f} (valve_c x {c['key'].rsplit('.', 1)[-1]}), ratio {c['ratio']:.3f}: "
            f"{c['verdict']} (tolerance ±{c['tolerance'] * 100:g} %)")
