"""Simulations in lockstep: up to LANES simulations that share the plant and the time grid, each
with its own controller, state and valves, stepped together (batch simulation).

A 6 s simulation's RK4 step is throughput-bound: its divisions, square roots and polynomials
keep the core's floating-point units busy, so interleaving two scalar simulations gained
nothing. Here each RK4 stage evaluates the plant's one right-hand side (`plant._rates`) in a
loop over the lanes, and LLVM turns that loop into vector instructions (8 doubles per AVX-512
register; the lane is the fastest index of every row of the work array). The valves' branches
become selects, so a lane pays for the flows of every valve state, and the vented exergy's
logarithm is taken apart, lane by lane, only where air leaves. A lane costs about 0.36-0.46 of a
scalar simulation (measured: docs/performance.md).

Each lane computes the same operations as `simulate` on its own configuration. The compiler
may fuse them differently in vector form, so a lane's results match `simulate`'s to rounding
(tested with a tolerance, never bits), like any two kernels (ppam_core/jit.py)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ppam_core import plant as pl
from ppam_core import pneumatics as pnm
from ppam_core.config import ExperimentConfig
from ppam_core.controller import OUT_SIZE, STATE_SIZE
from ppam_core.jit import kernel, long_kernel
from ppam_core.params import ResolvedParams
from ppam_core.plant import PlantParams
from ppam_core.records import COLUMNS
from ppam_core.signals import N_SIGNALS
from ppam_core.simulate import (
    SimulationResult,
    control_sample,
    prepared_run,
    simulate_prepared,
    simulation_result,
    store_accumulators,
)

LANES = 16  # two AVX-512 registers of doubles: cheaper per lane than 8 or 32 (measured)
# A batch costs all LANES lanes whatever it holds (16 lanes ~ 6 scalar simulations, measured):
# with fewer simulations than this, `simulate` one after the other is cheaper.
MIN_BATCH = 7

# Rows of the work array, LANES entries each.
_Y = 0  # the state, STATE_SIZE rows (plant.THETA ... plant.AIR_DRAWN2)
_SIN, _COS = 16, 17  # of theta at the step's start
_COUNTS = 18  # 4 rows: plant.valve_counts
_D = 22  # 6 rows: the last stage's rates of the fed-back entries
_TOTAL = 28  # 16 rows: RK4's weighted sum of the stages
_XS = 44  # 6 rows: the stage's state
_SIN_S, _COS_S = 50, 51  # of theta at the stage
_VENT = 52  # 4 rows: both muscles' `pneumatics.vent_factors` at the stage
_ROWS = 56


@kernel(inline="always")
def _at(row: int, lane: int) -> int:
    return row * LANES + lane


# A 16-entry row group by hand: a tuple indexed in a loop compiles to a switch, which stops the
# vectoriser.
@kernel(inline="always")
def _row16(w, row: int, lane: int) -> tuple[float, ...]:
    return (w[_at(row, lane)], w[_at(row + 1, lane)], w[_at(row + 2, lane)], w[_at(row + 3, lane)],
            w[_at(row + 4, lane)], w[_at(row + 5, lane)], w[_at(row + 6, lane)], w[_at(row + 7, lane)],
            w[_at(row + 8, lane)], w[_at(row + 9, lane)], w[_at(row + 10, lane)], w[_at(row + 11, lane)],
            w[_at(row + 12, lane)], w[_at(row + 13, lane)], w[_at(row + 14, lane)], w[_at(row + 15, lane)])


@kernel(inline="always")
def _set_row16(w, row: int, lane: int, values: tuple[float, ...]) -> None:
    (w[_at(row, lane)], w[_at(row + 1, lane)], w[_at(row + 2, lane)], w[_at(row + 3, lane)],
     w[_at(row + 4, lane)], w[_at(row + 5, lane)], w[_at(row + 6, lane)], w[_at(row + 7, lane)],
     w[_at(row + 8, lane)], w[_at(row + 9, lane)], w[_at(row + 10, lane)], w[_at(row + 11, lane)],
     w[_at(row + 12, lane)], w[_at(row + 13, lane)], w[_at(row + 14, lane)], w[_at(row + 15, lane)]) = values


@kernel(inline="always")
def _rotate_lanes(w, sin_row: int, cos_row: int, h: float, theta_row: int, rate_row: int) -> None:
    """sin and cos of theta + h * rate into the given rows, from those of theta (`sin_cos_after`:
    the series in the vector loop, the library for the rare lane whose angle moves further)."""
    far = False
    for j in range(LANES):
        delta = h * w[_at(rate_row, j)]
        w[_at(sin_row, j)], w[_at(cos_row, j)] = pl.rotated_by_series(w[_at(_SIN, j)], w[_at(_COS, j)], delta)
        far |= abs(delta) > pl.ROTATION_SERIES_MAX_RAD
    if far:
        for j in range(LANES):
            delta = h * w[_at(rate_row, j)]
            if abs(delta) > pl.ROTATION_SERIES_MAX_RAD:
                angle = w[_at(theta_row, j)] + delta
                w[_at(sin_row, j)], w[_at(cos_row, j)] = math.sin(angle), math.cos(angle)


@kernel(inline="always")
def _add_vented_exergy(w, weight: float) -> None:
    """The stage's vented exergy rates into RK4's sum, lane by lane: the logarithm is taken only
    where air leaves. In the vector loop it was taken for every lane and muscle at every stage
    (scalar calls, there is no vector logarithm here): two fifths of a lockstep step."""
    for j in range(LANES):
        for k in range(2):
            rate = pnm.vented_exergy_rate_w(w[_at(_VENT + 2 * k, j)], w[_at(_VENT + 2 * k + 1, j)])
            if rate != 0.0:
                w[_at(_TOTAL + pl.EXERGY_EX1 + 2 * k, j)] += weight * rate


@kernel(inline="always")
def _rk4_lanes(w, prm: PlantParams, dt_s: float) -> None:
    """`plant.rk4_step` for every lane: the same stages, weights and sums."""
    for stage in range(4):
        h, weight = pl.rk4_stage(stage, dt_s)
        if stage == 0:
            for j in range(LANES):
                for i in range(6):
                    w[_at(_XS + i, j)] = w[_at(_Y + i, j)]
                w[_at(_SIN_S, j)] = w[_at(_SIN, j)]
                w[_at(_COS_S, j)] = w[_at(_COS, j)]
        else:
            for j in range(LANES):
                for i in range(6):
                    w[_at(_XS + i, j)] = w[_at(_Y + i, j)] + h * w[_at(_D + i, j)]
            _rotate_lanes(w, _SIN_S, _COS_S, h, _Y, _D)
        for j in range(LANES):
            d, vent = pl.rates_but_vented_exergy(
                (w[_at(_XS, j)], w[_at(_XS + 1, j)], w[_at(_XS + 2, j)], w[_at(_XS + 3, j)], w[_at(_XS + 4, j)],
                 w[_at(_XS + 5, j)]),
                w[_at(_SIN_S, j)], w[_at(_COS_S, j)],
                (w[_at(_COUNTS, j)], w[_at(_COUNTS + 1, j)], w[_at(_COUNTS + 2, j)], w[_at(_COUNTS + 3, j)]), prm)
            for i in range(6):
                w[_at(_D + i, j)] = d[i]
            w[_at(_VENT, j)], w[_at(_VENT + 1, j)], w[_at(_VENT + 2, j)], w[_at(_VENT + 3, j)] = vent
            total = d if stage == 0 else pl._plus_scaled(_row16(w, _TOTAL, j), weight, d)
            _set_row16(w, _TOTAL, j, total)
        _add_vented_exergy(w, weight)
    _rotate_lanes(w, _SIN_S, _COS_S, dt_s / 6.0, _Y, _TOTAL)
    for j in range(LANES):
        for i in range(pl.STATE_SIZE):
            w[_at(_Y + i, j)] += dt_s / 6.0 * w[_at(_TOTAL + i, j)]
        w[_at(_SIN, j)] = w[_at(_SIN_S, j)]
        w[_at(_COS, j)] = w[_at(_COS_S, j)]


@kernel(inline="always")
def _set_counts(w, active, prm: PlantParams) -> None:
    for j in range(LANES):
        (w[_at(_COUNTS, j)], w[_at(_COUNTS + 1, j)], w[_at(_COUNTS + 2, j)],
         w[_at(_COUNTS + 3, j)]) = pl.valve_counts(active[j], prm)


# Called, not inlined, once per sample: numba's inliner copies a callee's whole inlined IR block by
# block, each block with its own copy of the scope (numba issue #8989), so one more level of
# inlining here cost 13 s of the kernel's 29 s cold compile (measured); the call costs nothing.
@kernel()
def advance_lanes(w, ys, active, pending, delay_steps: int, n_steps: int, dt_s: float, prm: PlantParams) -> None:
    """`plant.advance` for every lane: ys (LANES, STATE_SIZE) integrated n_steps, each lane's
    valves following its row of `active` for delay_steps, then of `pending`."""
    for j in range(LANES):
        for i in range(pl.STATE_SIZE):
            w[_at(_Y + i, j)] = ys[j, i]
        w[_at(_SIN, j)], w[_at(_COS, j)] = math.sin(ys[j, pl.THETA]), math.cos(ys[j, pl.THETA])
    _set_counts(w, active, prm)
    for step in range(n_steps):
        if step == delay_steps:
            for j in range(LANES):
                pl._issue(active[j], pending[j])
            _set_counts(w, active, prm)
        _rk4_lanes(w, prm, dt_s)
    if delay_steps >= n_steps:
        for j in range(LANES):
            pl._issue(active[j], pending[j])
    for j in range(LANES):
        for i in range(pl.STATE_SIZE):
            ys[j, i] = w[_at(_Y + i, j)]


@long_kernel()
def simulate_lanes_kernel(
    pp: PlantParams, cps, ys, n_samples: int, substeps: int, delay_steps: int, step_s: float,
    counts_per_rev: int, quantise: bool, rec, acc, drawn,
) -> None:
    """`simulate_kernel` for LANES simulations: cps, a tuple of LANES ControllerParams; ys
    (LANES, STATE_SIZE); rec, acc, drawn with a leading lane axis."""
    w = np.zeros(_ROWS * LANES)
    cs = np.zeros((LANES, STATE_SIZE))
    out = np.zeros((LANES, OUT_SIZE))
    signals = np.zeros((LANES, N_SIGNALS), dtype=np.int64)
    active = np.zeros((LANES, N_SIGNALS), dtype=np.int64)
    for k in range(n_samples):
        for j in range(LANES):
            control_sample(pp, cps[j], cs[j], ys[j], k, counts_per_rev, quantise, rec[j, k], acc[j, k], drawn[j, k],
                           out[j], signals[j])
        advance_lanes(w, ys, active, signals, delay_steps, substeps, step_s, pp)
    for j in range(LANES):
        store_accumulators(ys[j], acc[j, n_samples], drawn[j, n_samples])


def _grid_key(cfg: ExperimentConfig, rp: ResolvedParams, n_samples: int) -> tuple:
    """What the lanes of one batch share: the plant, the time grid and the sensors' model."""
    return (rp.plant, rp.substeps, rp.delay_steps, rp.step_s, n_samples, cfg.controller.sample_time_s,
            cfg.sensors.encoder_counts_per_rev, cfg.sensors.ideal)


def simulate_many(
    configs: Sequence[ExperimentConfig], initial_states: Sequence[np.ndarray | None] | None = None,
) -> list[SimulationResult]:
    """[simulate(cfg, start) for each], the simulations that share a grid (`_grid_key`) run
    LANES at a time in lockstep."""
    starts = list(initial_states) if initial_states is not None else [None] * len(configs)
    prepared = [prepared_run(cfg, start) for cfg, start in zip(configs, starts, strict=True)]
    groups: dict[tuple, list[int]] = {}
    for i, (cfg, (rp, n, _)) in enumerate(zip(configs, prepared, strict=True)):
        groups.setdefault(_grid_key(cfg, rp, n), []).append(i)
    results: dict[int, SimulationResult] = {}
    for members in groups.values():
        for first in range(0, len(members), LANES):
            batch = members[first:first + LANES]
            if len(batch) < MIN_BATCH:
                results.update((i, simulate_prepared(configs[i], *prepared[i])) for i in batch)
            else:
                results.update(zip(batch, _simulate_batch([configs[i] for i in batch], [prepared[i] for i in batch]),
                                   strict=True))
    return [results[i] for i in range(len(configs))]


def _simulate_batch(
    configs: list[ExperimentConfig], prepared: list[tuple[ResolvedParams, int, np.ndarray]],
) -> list[SimulationResult]:
    """One lockstep run of up to LANES simulations; empty lanes repeat the last one."""
    padded = prepared + [prepared[-1]] * (LANES - len(prepared))
    rp, n, _ = padded[0]
    cfg = configs[0]
    ys = np.array([y for _, _, y in padded], dtype=np.float64)
    rec = np.zeros((LANES, n, len(COLUMNS)))
    acc = np.zeros((LANES, n + 1, 8))
    drawn = np.zeros((LANES, n + 1, 2))
    simulate_lanes_kernel(
        rp.plant, tuple(p[0].controller for p in padded), ys, n, rp.substeps, rp.delay_steps, rp.step_s,
        cfg.sensors.encoder_counts_per_rev, not cfg.sensors.ideal, rec, acc, drawn,
    )
    return [simulation_result(c, rec[j], acc[j], drawn[j]) for j, c in enumerate(configs)]

