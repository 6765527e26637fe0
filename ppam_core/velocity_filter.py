"""First-order low-pass on the differentiated encoder angle, bilinear with pre-warping (4.6-4.9)."""

from __future__ import annotations

import math
from typing import NamedTuple

from ppam_core.jit import kernel


class FilterCoefficients(NamedTuple):
    """H_d(z) = (b1 z + b0) / (z + a0), normalised so that a1 = 1 (4.9)."""

    b1: float
    b0: float
    a0: float


PASS_THROUGH = FilterCoefficients(1.0, 0.0, 0.0)  # y = x: the unfiltered first difference (Figure 4.15)


def lowpass_coefficients(cutoff_hz: float, sample_time_s: float) -> FilterCoefficients:
    omega_d = 2.0 * math.pi * cutoff_hz
    omega_a = 2.0 / sample_time_s * math.tan(omega_d * sample_time_s / 2.0)  # (4.7)
    k = 2.0 / (sample_time_s * omega_a)  # H_a(s) = 1/(s/omega_a + 1) (4.6) at s = k (z-1)/(z+1) (4.8)
    return FilterCoefficients(1.0 / (k + 1.0), 1.0 / (k + 1.0), (1.0 - k) / (k + 1.0))


@kernel(inline="always")
def filter_step(fc: FilterCoefficients, x: float, x_prev: float, y_prev: float) -> float:
    return fc.b1 * x + fc.b0 * x_prev - fc.a0 * y_prev
