"""One valve's conductance from its valve test: the test's record (every tick of it,
the preset included) replayed through the plant like any other record, with only the pulsed
signal's `model.pneumatics.valve_c_scale[i]` free, then judged against the configuration's
nominal C (`valve_c` x `valve_c_scale[i]`, per valve; an exhaust signal drives a pair of them).

The flow is linear in C in both regimes of (3.18), so the fitted ratio to the nominal is the
valve's share of its catalogue conductance: a partly blocked valve is a fraction of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ppam_core.identification.fit import identify
from ppam_core.identification.menu import entry_for
from ppam_core.identification.record import Record
from ppam_core.identification.valve_verdict import C_TOLERANCE, SCALE_BOUNDS, valve_scale_key, verdict
from ppam_core.signals import signal_index


@dataclass(frozen=True)
class ValveConductance:
    key: str  # model.pneumatics.valve_c_scale[i]
    nominal_c: float  # Std.l/min/bar per valve: valve_c x valve_c_scale[i] of the configuration
    fitted_c: float
    stderr_c: float  # inf when the record cannot determine it
    ratio: float  # fitted / nominal
    verdict: str  # one of VERDICTS
    tolerance: float = C_TOLERANCE
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        finite = math.isfinite(self.stderr_c)
        return {"key": self.key, "nominal_c_std_l_min_bar": self.nominal_c, "c_std_l_min_bar": self.fitted_c,
                "stderr_std_l_min_bar": self.stderr_c if finite else None, "ratio": self.ratio,
                "ratio_stderr": self.stderr_c / self.nominal_c if finite and self.nominal_c > 0 else None,
                "verdict": self.verdict, "tolerance": self.tolerance, "note": self.note}


def valve_conductance(rec: Record, muscle: int, signal: str, executor: Any = None) -> ValveConductance:
    """Fit the pulsed signal's conductance factor to the record of its valve test."""
    key = valve_scale_key(muscle, signal)
    pn = rec.config.model.pneumatics
    nominal_scale = pn.valve_c_scale[signal_index(muscle, signal)]
    lo, hi = SCALE_BOUNDS
    result = identify([rec], [entry_for(key)], rec.config, {key: (min(lo, nominal_scale), max(hi, nominal_scale))},
                      executor)
    est = result.parameters[0]
    nominal_c = pn.valve_c * nominal_scale
    ratio = est.value / nominal_scale if nominal_scale > 0 else math.nan
    return ValveConductance(key, nominal_c, pn.valve_c * est.value, pn.valve_c * est.stderr, ratio,
                            verdict(ratio, est.identifiable), note=est.note)
