"""The valve-exclusivity rule: no muscle ever has an inlet and an exhaust open together (the
safe side wins: its inlets close). One compiled rule, applied by the interlock to every write
(hardware/interlock.py) and inline in the experiment's compiled tick (ppam_core/tick.py)."""

from __future__ import annotations

from ppam_core.jit import kernel
from ppam_core.signals import N_SIGNALS, open_valve_counts, write_valve_counts


@kernel(inline="always")
def close_conflicting_inlets(signals) -> int:
    """Close the inlets of any muscle whose inlet and exhaust are both open in `signals` (in
    place); returns how many muscles needed it (0 for a correct controller)."""
    corrected = 0
    for muscle in (1, 2):
        n_in, n_ex = open_valve_counts(signals, muscle)
        if n_in > 0.0 and n_ex > 0.0:
            write_valve_counts(signals, muscle, 0, int(n_ex))
            corrected += 1
    return corrected


@kernel()
def exclusive_signals(signals) -> int:
    """`close_conflicting_inlets` called from Python (one kernel call)."""
    return close_conflicting_inlets(signals)


@kernel()
def gate_signals(commanded, out) -> int:
    """`out` = `commanded` with `close_conflicting_inlets` applied, in one kernel call."""
    for i in range(N_SIGNALS):
        out[i] = commanded[i]
    return close_conflicting_inlets(out)
