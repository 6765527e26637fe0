"""Bounded nonlinear least squares of the replayed records against the measured ones.

Residuals: simulated minus measured angle and gauge pressures at every sample (the windows'
first samples, which are the restart states, excluded), each divided by its channel's noise
sigma, so the channels weigh by what the sensors can tell. `scipy.optimize.least_squares`
(trust region reflective, within bounds) on parameters scaled to order one; the Jacobian by
forward differences, its columns evaluated as one batch of parameter sets on the executor.
Uncertainty from the Jacobian at the optimum: cov = s^2 (J^T J)^-1 with s^2 the residual
variance per degree of freedom (so a misfit model widens its own error bars); correlations
from cov. A parameter is flagged when the data cannot separate it: a near-null direction of
the column-normalised Jacobian, no sensitivity at all, or a standard error above a quarter of its
value (a pair correlated at 0.98 or more is named either way); each warning says which.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppam_core.config import ExperimentConfig
from ppam_core.identification.menu import MenuEntry, check_bounds, config_value, with_values
from ppam_core.identification.record import Record
from ppam_core.identification.replay import WindowStarts, replay, window_starts
from ppam_core.params import plant_params
from ppam_core.studies.executor import map_tasks, worker_count

NULL_DIRECTION = 1e-3  # singular value ratio of the normalised Jacobian below which data cannot tell
CORRELATED = 0.98
VAGUE = 0.25  # a standard error above this share of the value (or of a tenth of the bounds) says nothing
DIFF_STEP = 1e-6  # forward-difference step on the scaled parameters (the replay is smooth in them)
OFFSET_STEP = 1e-4


# Each window's restart state is estimated from the measurements (angle and velocity by a local
# fit of the encoder angle, pressures as read), and those estimates carry the sensors' noise: a
# velocity off by 0.02 rad/s moves the angle 4 mrad over a window, ten times the encoder's
# resolution. So the restart velocity and pressures of every window are solved for too
# (nuisance parameters of the multiple shooting); the model parameters' errors come from the
# whole problem, so they include what those unknowns leave undetermined.
OFFSET_SCALES = (0.05, 500.0, 500.0)  # rad/s, Pa, Pa: typical size of the restart corrections
OFFSET_BOUNDS = (2.0, 0.3e5, 0.3e5)


@dataclass(frozen=True)
class Problem:
    records: tuple[Record, ...]
    keys: tuple[str, ...]
    model_base: ExperimentConfig  # the nominal model: every key not identified keeps its value here
    windows: tuple[WindowStarts, ...]
    sigmas: tuple[tuple[float, float, float], ...]

    @property
    def n_windows(self) -> int:
        return sum(len(w.starts) for w in self.windows)

    def plant_config(self, rec: Record, values: Sequence[float]) -> ExperimentConfig:
        base = rec.config.model_copy(update={"model": self.model_base.model})
        return with_values(base, dict(zip(self.keys, (float(v) for v in values), strict=True)))

    def simulate(self, values: Sequence[float], offsets: np.ndarray | None = None) -> list[np.ndarray]:
        out = []
        first = 0
        for rec, win in zip(self.records, self.windows, strict=True):
            cfg = self.plant_config(rec, values)
            n = len(win.starts)
            if offsets is not None:
                win = WindowStarts(win.starts, win.states + np.column_stack([np.zeros(n), offsets[first:first + n]]))
            first += n
            out.append(replay(rec, win, plant_params(cfg), cfg.model.pneumatics.valve_delay_s))
        return out

    def _masks(self) -> list[np.ndarray]:
        masks = []
        for rec, win in zip(self.records, self.windows, strict=True):
            mask = np.ones(rec.samples, dtype=bool)
            mask[win.starts] = False
            masks.append(mask)
        return masks

    def residuals(self, values: Sequence[float], offsets: np.ndarray | None = None) -> np.ndarray:
        parts = []
        sims = self.simulate(values, offsets)
        for rec, sig, sim, mask in zip(self.records, self.sigmas, sims, self._masks(), strict=True):
            for j, meas in enumerate((rec.theta_rad, rec.p1_bar, rec.p2_bar)):
                parts.append((sim[mask, j] - meas[mask]) / sig[j])
        return np.concatenate(parts)

    def residual_windows(self) -> np.ndarray:
        """The global window index of every residual (same order as `residuals`)."""
        parts = []
        first = 0
        for rec, win, mask in zip(self.records, self.windows, self._masks(), strict=True):
            idx = np.searchsorted(win.starts, np.arange(rec.samples), side="right") - 1 + first
            parts += [idx[mask]] * 3
            first += len(win.starts)
        return np.concatenate(parts)

    def channel_rms(self, values: Sequence[float], offsets: np.ndarray | None = None) -> dict[str, float]:
        sq = np.zeros(3)
        count = 0
        for rec, sim, mask in zip(self.records, self.simulate(values, offsets), self._masks(), strict=True):
            for j, meas in enumerate((rec.theta_rad, rec.p1_bar, rec.p2_bar)):
                sq[j] += float(np.sum((sim[mask, j] - meas[mask]) ** 2))
            count += int(mask.sum())
        rms = np.sqrt(sq / max(count, 1))
        return {"theta_deg": math.degrees(rms[0]), "p1_bar": float(rms[1]), "p2_bar": float(rms[2])}


def make_problem(records: Sequence[Record], entries: Sequence[MenuEntry], model_base: ExperimentConfig) -> Problem:
    return Problem(tuple(records), tuple(e.key for e in entries), model_base,
                   tuple(window_starts(r) for r in records), tuple(r.noise_sigmas() for r in records))


@dataclass(frozen=True)
class EvalTask:
    """Many parameter sets of one problem: one round trip to a worker evaluates them all."""

    problem: Problem
    points: tuple[tuple[tuple[float, ...], np.ndarray], ...]  # (model values, restart offsets)


def evaluate_task(task: EvalTask) -> list[np.ndarray]:
    """Module-level so that process pools and Dask workers import it by reference."""
    return [task.problem.residuals(v, o) for v, o in task.points]


@dataclass(frozen=True)
class ParameterEstimate:
    key: str
    value: float
    stderr: float  # inf when the data cannot determine it
    initial: float
    bounds: tuple[float, float]
    identifiable: bool
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "stderr": self.stderr if math.isfinite(self.stderr) else None,
                "initial": self.initial, "bounds": list(self.bounds), "identifiable": self.identifiable,
                "note": self.note}


@dataclass(frozen=True)
class Identification:
    parameters: list[ParameterEstimate]
    correlation: np.ndarray
    rms_before: dict[str, float]
    rms_after: dict[str, float]
    wall_s: float
    evaluations: int
    records: list[str]
    warnings: list[str] = field(default_factory=list)
    simulated_before: list[np.ndarray] = field(default_factory=list, repr=False)
    simulated_after: list[np.ndarray] = field(default_factory=list, repr=False)

    def values(self, identifiable_only: bool = True) -> dict[str, float]:
        return {p.key: p.value for p in self.parameters if p.identifiable or not identifiable_only}

    def as_dict(self) -> dict[str, Any]:
        keys = [p.key for p in self.parameters]
        corr = [[None if not math.isfinite(c) else float(c) for c in row] for row in self.correlation]
        return {
            "parameters": {p.key: p.as_dict() for p in self.parameters},
            "correlation": {"keys": keys, "matrix": corr},
            "residual_rms": {"before": self.rms_before, "after": self.rms_after},
            "wall_s": self.wall_s, "evaluations": self.evaluations, "records": self.records,
            "warnings": self.warnings,
        }


ProgressFn = Callable[[int, int], None]


MAX_ITERATIONS = 30  # least-squares iterations (a function and a Jacobian evaluation each)


def identify(
    records: Sequence[Record], entries: Sequence[MenuEntry], model_base: ExperimentConfig,
    bounds: dict[str, tuple[float, float]] | None = None, executor: Any = None,
    progress: ProgressFn | None = None, max_iterations: int = MAX_ITERATIONS,
) -> Identification:
    from scipy.optimize import least_squares  # here, not at import: ~1 s that every process would pay

    started = time.perf_counter()
    problem = make_problem(records, entries, model_base)
    x0 = np.array([config_value(model_base, e.key) for e in entries])
    bnds = []
    for e, nominal in zip(entries, x0, strict=True):
        b = (bounds or {}).get(e.key, e.bounds)
        check_bounds(e, b, nominal)
        bnds.append((float(b[0]), float(b[1])))
    lo = np.array([b[0] for b in bnds])
    hi = np.array([b[1] for b in bnds])
    scale = np.maximum(np.abs(x0), 0.1 * (hi - lo))
    n_w = problem.n_windows
    p = len(entries)
    off_scale = np.tile(OFFSET_SCALES, n_w)
    off_bound = np.tile(OFFSET_BOUNDS, n_w)
    z_lo = np.concatenate([lo / scale, -off_bound / off_scale])
    z_hi = np.concatenate([hi / scale, off_bound / off_scale])
    row_window = problem.residual_windows()
    evaluations = [0]
    cache: dict[bytes, np.ndarray] = {}
    workers = worker_count(executor)

    def point(z: np.ndarray) -> tuple[tuple[float, ...], np.ndarray]:
        return tuple(float(v) for v in z[:p] * scale), (z[p:] * off_scale).reshape(n_w, 3)

    def batch(zs: list[np.ndarray]) -> list[np.ndarray]:
        pts = [point(z) for z in zs]
        per_task = max(1, math.ceil(len(pts) / workers))
        tasks = [EvalTask(problem, tuple(pts[i:i + per_task])) for i in range(0, len(pts), per_task)]
        out = [r for chunk in map_tasks(executor, evaluate_task, tasks, chunk_size=1) for r in chunk]
        evaluations[0] += len(pts)
        if progress is not None:
            progress(len(pts), 0)
        return out

    def fun(z: np.ndarray) -> np.ndarray:
        key = z.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = batch([z])[0]
        return cache[key]

    def jac(z: np.ndarray) -> np.ndarray:
        """Forward differences: one evaluation per model parameter, and one per restart channel
        for all windows at once (a window's restart moves only its own residuals; the air
        temperature it hands to the next window is a second-order effect left out here)."""
        f0 = fun(z)
        zs, steps = [], []
        for i in range(p):
            h = -DIFF_STEP if z[i] + DIFF_STEP > z_hi[i] else DIFF_STEP
            zi = z.copy()
            zi[i] += h
            zs.append(zi)
            steps.append(h)
        for c in range(3):
            zc = z.copy()
            zc[p + c::3] += OFFSET_STEP
            zs.append(zc)
        cols = batch(zs)
        jm = np.zeros((f0.size, p + 3 * n_w))
        for i in range(p):
            jm[:, i] = (cols[i] - f0) / steps[i]
        rows = np.arange(f0.size)
        for c in range(3):
            d = (cols[p + c] - f0) / OFFSET_STEP
            jm[rows, p + 3 * row_window + c] = d
        return jm

    if progress is not None:
        progress(0, 0)
    z0 = np.concatenate([x0 / scale, np.zeros(3 * n_w)])
    res = least_squares(fun, z0, jac=jac, bounds=(z_lo, z_hi), method="trf", x_scale=1.0,
                        max_nfev=max_iterations, xtol=1e-10, ftol=1e-10, gtol=1e-10)
    z = res.x
    jz = jac(z)
    jz[:, :p] /= scale
    estimates, corr, warnings = _uncertainty(entries, z[:p] * scale, x0, bnds, jz, fun(z), p)
    values, offsets = point(z)
    zero = np.zeros((n_w, 3))
    return Identification(
        parameters=estimates, correlation=corr, rms_before=problem.channel_rms(x0, zero),
        rms_after=problem.channel_rms(values, offsets), wall_s=time.perf_counter() - started,
        evaluations=evaluations[0], records=[r.name for r in records], warnings=warnings,
        simulated_before=problem.simulate(x0, zero), simulated_after=problem.simulate(values, offsets),
    )


def _uncertainty(
    entries: Sequence[MenuEntry], values: np.ndarray, initial: np.ndarray, bounds: list[tuple[float, float]],
    full_jacobian: np.ndarray, residuals: np.ndarray, p: int,
) -> tuple[list[ParameterEstimate], np.ndarray, list[str]]:
    """The model parameters' marginal covariance: their Jacobian columns projected off the
    restart unknowns' columns (the Schur complement of J^T J), so an error that a restart could
    absorb does not count as information about the model."""
    m, total = full_jacobian.shape
    dof = max(m - total, 1)
    nuisance = full_jacobian[:, p:]
    jacobian = full_jacobian[:, :p]
    if nuisance.shape[1]:
        coef, *_ = np.linalg.lstsq(nuisance, jacobian, rcond=None)
        jacobian = jacobian - nuisance @ coef
    s2 = float(residuals @ residuals) / dof
    norms = np.linalg.norm(jacobian, axis=0)
    safe = np.where(norms > 0.0, norms, 1.0)
    jn = jacobian / safe
    _, sv, vt = np.linalg.svd(jn, full_matrices=False)
    weak = np.zeros(p, dtype=bool)
    weak |= norms == 0.0
    for k, s in enumerate(sv):
        if s < NULL_DIRECTION * sv[0]:
            weak |= np.abs(vt[k]) > 0.3
    # cov of the normalised problem, then back to the parameters' units
    with np.errstate(divide="ignore", over="ignore"):  # a null singular value: inf, flagged below
        inv_sv2 = np.where(sv > NULL_DIRECTION * sv[0], 1.0 / np.maximum(sv, 1e-300) ** 2, np.inf)
    with np.errstate(invalid="ignore"):
        cov_n = (vt.T * inv_sv2) @ vt if np.all(np.isfinite(inv_sv2)) else None
    warnings: list[str] = []
    if cov_n is not None:
        cov = cov_n / np.outer(safe, safe) * s2
        std = np.sqrt(np.diag(cov))
        corr = cov / np.outer(std, std)
    else:
        std = np.full(p, math.inf)
        corr = np.full((p, p), math.nan)
        # the well-determined part still has meaningful errors: the pseudo-inverse on it
        good = ~weak
        if good.any():
            jg = jacobian[:, good]
            covg = np.linalg.pinv(jg.T @ jg) * s2
            std[good] = np.sqrt(np.diag(covg))
            sg = std[good]
            corr_g = covg / np.outer(sg, sg)
            idx = np.flatnonzero(good)
            corr[np.ix_(idx, idx)] = corr_g
    keys = [e.key for e in entries]
    # A correlated pair is still determined when the records are rich enough: its errors are
    # inflated, and it is the size of those errors that says whether the values mean anything.
    vague = np.zeros(p, dtype=bool)
    for i in range(p):
        typical = max(abs(float(values[i])), 0.1 * (bounds[i][1] - bounds[i][0]))
        vague[i] = not weak[i] and std[i] > VAGUE * typical
    for i in range(p):
        for j in range(i + 1, p):
            if math.isfinite(corr[i, j]) and abs(corr[i, j]) >= CORRELATED:
                if vague[i] or vague[j]:
                    weak[i] = weak[j] = True
                    warnings.append(f"{keys[i]} and {keys[j]} are correlated {corr[i, j]:+.3f}: the data cannot "
                                    "separate them; fix one, or add a record that excites them differently")
                else:
                    warnings.append(f"{keys[i]} and {keys[j]} are correlated {corr[i, j]:+.3f}: determined, but "
                                    "their errors are inflated by it")
    weak |= vague
    for i in np.flatnonzero(vague):
        if not any(keys[i] in w for w in warnings):  # e.g. valve_b from choked flow only: (3.18a) has no b
            warnings.append(f"{keys[i]}: ± {std[i]:.2g} on {values[i]:.4g}, more than {VAGUE:.0%} of it (or of a "
                            "tenth of its bounds): these records barely depend on it")
    if np.any(norms == 0.0):
        for i in np.flatnonzero(norms == 0.0):
            warnings.append(f"{keys[i]}: the records do not depend on it at all")
    null_keys = [keys[i] for i in range(p) if weak[i] and not any(keys[i] in w for w in warnings)]
    if null_keys:
        warnings.append(f"{', '.join(null_keys)}: only a combination of them is determined by these records")
    for i in range(p):
        if weak[i]:
            std[i] = math.inf
    estimates = []
    for i, e in enumerate(entries):
        note = "" if not weak[i] else "not identifiable from these records: keep the nominal value"
        estimates.append(ParameterEstimate(e.key, float(values[i]), float(std[i]), float(initial[i]),
                                           bounds[i], not weak[i], note))
    return estimates, corr, warnings
