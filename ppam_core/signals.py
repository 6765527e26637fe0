"""The valve-signal layout (SPEC §5, thesis §2.3): the one place that knows it.

Each muscle has 2 inlet valves and 4 exhaust valves on 4 electrical signals: inlet A, inlet B,
exhaust pair A, exhaust pair B (an exhaust signal drives two valves). The 8-signal vector is
muscle 1's four, then muscle 2's. Open-valve counts are therefore inlet in {0, 1, 2} and
exhaust in {0, 2, 4}.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from ppam_core.jit import kernel

SIGNAL_KINDS = ("inlet_a", "inlet_b", "exhaust_a", "exhaust_b")
SignalKind = Literal["inlet_a", "inlet_b", "exhaust_a", "exhaust_b"]
SIGNALS_PER_MUSCLE = 4
N_SIGNALS = 2 * SIGNALS_PER_MUSCLE
INLET_A, INLET_B, EXHAUST_A, EXHAUST_B = range(SIGNALS_PER_MUSCLE)
SIGNAL_NAMES = tuple(f"m{m}_{kind}" for m in (1, 2) for kind in SIGNAL_KINDS)
# The safe state (SPEC §11, the safety board): inlets closed, every exhaust open.
SAFE_SIGNALS = (0, 0, 1, 1, 0, 0, 1, 1)
INLET_SIGNALS = (0, 1, 4, 5)
EXHAUST_SIGNALS = (2, 3, 6, 7)


def signal_index(muscle: int, kind: str) -> int:
    """Index in the 8-signal vector of `kind` (inlet_a|inlet_b|exhaust_a|exhaust_b) of muscle 1|2."""
    if muscle not in (1, 2) or kind not in SIGNAL_KINDS:
        raise ValueError(f"no valve signal '{kind}' on muscle {muscle}: muscle in 1|2, signal in "
                         + "|".join(SIGNAL_KINDS))
    return (muscle - 1) * SIGNALS_PER_MUSCLE + SIGNAL_KINDS.index(kind)


@kernel(inline="always")
def open_valve_counts(signals, muscle: int) -> tuple[float, float]:
    """(inlet valves open, exhaust valves open) of muscle 1 or 2."""
    base = (muscle - 1) * SIGNALS_PER_MUSCLE
    n_in = float(signals[base + INLET_A] + signals[base + INLET_B])
    n_ex = 2.0 * float(signals[base + EXHAUST_A] + signals[base + EXHAUST_B])
    return n_in, n_ex


@kernel(inline="always")
def conductance_weighted_counts(signals, c_scale, muscle: int) -> tuple[float, float]:
    """`open_valve_counts` with each signal's valves weighted by their conductance relative to
    the nominal C (model.pneumatics.valve_c_scale): the flow of (3.18) is linear in C, so a weak
    valve is a fractional valve. All factors 1 gives exactly `open_valve_counts`."""
    base = (muscle - 1) * SIGNALS_PER_MUSCLE
    n_in = signals[base + INLET_A] * c_scale[base + INLET_A] + signals[base + INLET_B] * c_scale[base + INLET_B]
    n_ex = 2.0 * (signals[base + EXHAUST_A] * c_scale[base + EXHAUST_A] + signals[base + EXHAUST_B] * c_scale[base + EXHAUST_B])
    return n_in, n_ex


@kernel(inline="always")
def write_valve_counts(signals, muscle: int, inlets: int, exhausts: int) -> None:
    """Open-valve counts (inlets 0-2, exhausts 0/2/4) to the muscle's 4 signals."""
    base = (muscle - 1) * SIGNALS_PER_MUSCLE
    signals[base + INLET_A] = 1 if inlets >= 1 else 0
    signals[base + INLET_B] = 1 if inlets >= 2 else 0
    signals[base + EXHAUST_A] = 1 if exhausts >= 2 else 0
    signals[base + EXHAUST_B] = 1 if exhausts >= 4 else 0


def valve_counts_of(signals: np.ndarray, muscle: int) -> tuple[np.ndarray, np.ndarray]:
    """Open inlet and exhaust valves of a muscle over rows of 8 signals (shape (n, 8))."""
    base = (muscle - 1) * SIGNALS_PER_MUSCLE
    inlets = signals[:, base + INLET_A] + signals[:, base + INLET_B]
    exhausts = 2.0 * (signals[:, base + EXHAUST_A] + signals[:, base + EXHAUST_B])
    return inlets, exhausts
