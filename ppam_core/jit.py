"""One compile policy for every kernel: cached to disk (warm start), numpy error model (no
per-division zero checks in the 50 us plant loop)."""

from functools import partial

from numba import njit

kernel = partial(njit, cache=True, error_model="numpy")
