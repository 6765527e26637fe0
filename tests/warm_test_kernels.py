"""Compile the kernel specialisations that only the tests call from Python into the disk cache:
test_invariants hands `plant_rhs` to scipy's DOP853 and steps `rk4_step`, `valve_counts` and
`sin_cos_after` itself. `make test` runs this in its cache step, before pytest, as `make setup`
runs server/cli/warm_kernels.py for the product's kernels: on a fresh clone these compiles cost
~11 s of CPU inside the suite otherwise (measured with numba's compile events).

    python tests/warm_test_kernels.py
"""

from __future__ import annotations

import math

import numpy as np
from test_invariants import CLOSED, _holding_state

from ppam_core import plant as pl
from ppam_core.config import PLANT_STEP_S, load_config


def warm_test_kernels() -> None:
    prm, y = _holding_state(load_config())  # the arguments the tests build, so the same types
    pl.plant_rhs(y, CLOSED, prm, np.zeros_like(y))
    counts = pl.valve_counts(CLOSED, prm)
    pl.rk4_step(y, math.sin(y[pl.THETA]), math.cos(y[pl.THETA]), counts, prm, PLANT_STEP_S)
    pl.sin_cos_after(0.0, 0.0, 1.0, 1e-3)


if __name__ == "__main__":
    warm_test_kernels()
