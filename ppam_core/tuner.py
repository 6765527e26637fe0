"""A bounded 1-D search over measured runs, robust to a rugged, noisy objective.

The objective of a rig run against one setting (the energy per period against p_s, Figure
4.19) is not smooth: the bang-bang valves switch in whole samples, so neighbouring settings jump
by up to ~1 J, and a curve may hold a second valley near a bound. So the search assumes no
unimodal curve and no derivative. It samples the range coarsely (COARSE points, both bounds
included), measures the run-to-run repeatability by repeating the best of them once, then
narrows in on the best value seen by golden-section steps into the wider gap beside it, until
its neighbours on both sides lie within `2 x resolution`. Where the best and the runner-up
differ by less than the measured repeatability, the less measured of the two is run again
before narrowing further.

Pure: the next value is a function of the runs so far, so a search resumed after a restart,
replaying the stored runs, continues exactly where it stopped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

COARSE = 5  # points over the range, bounds included: gaps of a quarter of the range
GOLDEN = (3.0 - math.sqrt(5.0)) / 2.0  # 0.382: the golden-section step into a gap
TIE_SIGMAS = 2.0  # "within repeatability": best and runner-up closer than this many standard errors


@dataclass(frozen=True)
class Trial:
    """One run of the search: the value it ran at, its objective and whether it met the constraint."""

    value: float
    objective: float
    feasible: bool = True


@dataclass(frozen=True)
class Point:
    """The runs at one value, pooled."""

    value: float
    mean: float
    n: int
    feasible: bool

    def score(self) -> tuple[int, float, float]:
        # feasible first; ties go to the lower value (less mean pressure, like the sweeps)
        return (0 if self.feasible else 1, self.mean, self.value)


@dataclass(frozen=True)
class Optimum:
    value: float
    objective: float
    value_uncertainty: float  # half the bracket between the best value's measured neighbours
    objective_uncertainty: float  # the standard error of its mean (0 on a repeatable rig)
    feasible: bool
    n_runs: int


def _key(value: float) -> float:
    return round(value, 9)


def pooled(trials: Sequence[Trial]) -> list[Point]:
    by_value: dict[float, list[Trial]] = {}
    for t in trials:
        by_value.setdefault(_key(t.value), []).append(t)
    return sorted((Point(v, sum(t.objective for t in ts) / len(ts), len(ts), all(t.feasible for t in ts))
                   for v, ts in by_value.items()), key=lambda p: p.value)


def repeatability(trials: Sequence[Trial]) -> float:
    """The pooled standard deviation of repeated runs at one value (0 without repeats)."""
    by_value: dict[float, list[float]] = {}
    for t in trials:
        by_value.setdefault(_key(t.value), []).append(t.objective)
    ss = dof = 0.0
    for objs in by_value.values():
        if len(objs) > 1:
            m = sum(objs) / len(objs)
            ss += sum((o - m) ** 2 for o in objs)
            dof += len(objs) - 1
    return math.sqrt(ss / dof) if dof else 0.0


class Search:
    """The search over [lo_value, hi_value] in steps of `resolution`, at most `max_runs` runs."""

    def __init__(self, lo_value: float, hi_value: float, resolution: float, max_runs: int = 12):
        if not lo_value < hi_value:
            raise ValueError(f"search range [{lo_value:g}, {hi_value:g}] must have lo < hi")
        if resolution <= 0.0:
            raise ValueError(f"resolution must be positive, got {resolution:g}")
        self.lo, self.hi, self.resolution, self.max_runs = lo_value, hi_value, resolution, max_runs

    def snap(self, value: float) -> float:
        steps = round((value - self.lo) / self.resolution)
        return _key(min(self.hi, max(self.lo, self.lo + steps * self.resolution)))

    def coarse(self) -> list[float]:
        return list(dict.fromkeys(self.snap(self.lo + i * (self.hi - self.lo) / (COARSE - 1)) for i in range(COARSE)))

    def next_value(self, trials: Sequence[Trial]) -> float | None:
        """The value to run next, or None when the search has ended (converged or out of runs)."""
        if len(trials) >= self.max_runs:
            return None
        points = pooled(trials)
        seen = {p.value for p in points}
        for value in self.coarse():
            if value not in seen:
                return value
        ranked = sorted(points, key=Point.score)
        best = ranked[0]
        if len(trials) == len(self.coarse()):
            return best.value  # one repeat: how repeatable is a run here?
        sigma = repeatability(trials)
        if sigma > 0.0 and len(ranked) > 1:
            runner = ranked[1]
            if runner.feasible == best.feasible and runner.mean - best.mean < TIE_SIGMAS * sigma * math.sqrt(
                    1.0 / best.n + 1.0 / runner.n):
                less = best if best.n <= runner.n else runner
                if less.n < 3:
                    return less.value
        by_value = {p.value: p for p in points}
        left = max((p.value for p in points if p.value < best.value), default=None)
        right = min((p.value for p in points if p.value > best.value), default=None)
        gaps = [(best.value - left, -1) if left is not None else (0.0, -1),
                (right - best.value, +1) if right is not None else (0.0, +1)]
        if max(gaps)[0] <= 2.0 * self.resolution + 1e-9:
            return None  # both neighbours within two steps: converged
        guess = _v_vertex(best, by_value.get(left), by_value.get(right))  # type: ignore[arg-type]
        if guess is not None:
            value = self.snap(guess)
            if value not in seen:
                return value
        gap, side = max(gaps)
        value = self.snap(best.value + side * max(GOLDEN * gap, self.resolution))
        if value in seen:  # snapped onto a measured value: one step in from the best instead
            value = self.snap(best.value + side * self.resolution)
        return None if value in seen else value

    def optimum(self, trials: Sequence[Trial]) -> Optimum | None:
        points = pooled(trials)
        if not points:
            return None
        best = min(points, key=Point.score)
        left = max((p.value for p in points if p.value < best.value), default=best.value)
        right = min((p.value for p in points if p.value > best.value), default=best.value)
        sigma = repeatability(trials)
        return Optimum(best.value, best.mean, (right - left) / 2.0, sigma / math.sqrt(best.n), best.feasible,
                       len(trials))


def _v_vertex(best: Point, left: Point | None, right: Point | None) -> float | None:
    """Where a symmetric V through the best point and its two neighbours has its vertex: on the
    side of the better neighbour, with the slope of the other side (energy against p_s is close
    to a V, its bang-bang steps aside). None when the points do not bracket a valley."""
    if left is None or right is None or not (left.feasible and right.feasible and best.feasible):
        return None
    if right.mean <= left.mean:  # the vertex lies between best and right
        slope = (left.mean - best.mean) / (best.value - left.value)
        if slope <= 0.0:
            return None
        c = (right.value + best.value) / 2.0 - (right.mean - best.mean) / (2.0 * slope)
    else:
        slope = (right.mean - best.mean) / (right.value - best.value)
        if slope <= 0.0:
            return None
        c = (left.value + best.value) / 2.0 + (left.mean - best.mean) / (2.0 * slope)
    return c if left.value < c < right.value else None

