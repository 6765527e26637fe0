"""Min/max decimation for display: a run of 300 000 ticks drawn on 1 500 pixels keeps every
peak. The samples in a time window are cut into equal buckets; each bucket becomes two points,
its extreme values in the order they occur, at the bucket's first and last time. A window with
no more than `max_points` samples is returned at full resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Decimated:
    t_s: np.ndarray
    values: dict[str, np.ndarray]
    samples_in_window: int
    decimated: bool


def window(t_s: np.ndarray, t0_s: float | None, t1_s: float | None) -> slice:
    """The index range of samples with t0 <= t <= t1 (t sorted ascending)."""
    i0 = 0 if t0_s is None else int(np.searchsorted(t_s, t0_s, side="left"))
    i1 = t_s.size if t1_s is None else int(np.searchsorted(t_s, t1_s, side="right"))
    return slice(i0, max(i0, i1))


def minmax(t_s: np.ndarray, values: dict[str, np.ndarray], max_points: int) -> Decimated:
    """`values` are equal-length channels sampled at `t_s`; at most `max_points` points out."""
    n = t_s.size
    if n <= max_points:
        return Decimated(t_s, values, n, False)
    buckets = max(1, max_points // 2)
    size = -(-n // buckets)  # ceil: the last bucket may be short
    buckets = -(-n // size)
    pad = buckets * size - n
    first = np.arange(buckets) * size
    last = np.minimum(first + size - 1, n - 1)
    t_out = np.empty(2 * buckets)
    t_out[0::2], t_out[1::2] = t_s[first], t_s[last]
    out = {}
    for name, v in values.items():
        b = np.concatenate([v, np.repeat(v[-1:], pad)]).reshape(buckets, size)
        lo, hi = b.argmin(axis=1), b.argmax(axis=1)
        rows = np.arange(buckets)
        early, late = np.minimum(lo, hi), np.maximum(lo, hi)
        d = np.empty(2 * buckets)
        d[0::2], d[1::2] = b[rows, early], b[rows, late]
        out[name] = d
    return Decimated(t_out, out, n, True)
