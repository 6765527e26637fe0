"""The tuner (ppam_core/tuner.py) on objectives it must handle: a rugged V whose neighbouring
values jump, a second valley at a bound, run-to-run noise. Pure: no rig."""

from __future__ import annotations

import math
import random

import pytest

from ppam_core.tuner import Search, Trial, repeatability


def rugged_v(centre: float, slope: float = 1.5, jag: float = 1.2):
    """A V with bang-bang steps: deterministic jags of up to `jag` between half-Nm neighbours,
    and a second, shallower valley at the upper bound like Figure 4.8's."""
    def f(x: float) -> float:
        steps = math.sin(x * 12.9898) * 43758.5453
        return slope * abs(x - centre) + jag * (steps - math.floor(steps)) + max(0.0, 30.0 - 2.0 * (52.0 - x))
    return f


def search_on(f, noise: float = 0.0, seed: int = 0) -> tuple[Search, list[Trial]]:
    rng = random.Random(seed)
    s = Search(6.0, 52.0, 0.5, 12)
    trials: list[Trial] = []
    while (v := s.next_value(trials)) is not None:
        trials.append(Trial(v, f(v) + rng.gauss(0.0, noise)))
    return s, trials


@pytest.mark.parametrize("centre", [9.0, 14.5, 17.0, 23.0, 27.0, 31.5, 34.0, 40.0, 46.0])
def test_the_tune_finds_a_rugged_valleys_one_nm_grid_optimum_within_1_nm_in_at_most_12_runs(centre: float) -> None:
    f = rugged_v(centre)
    grid_best = min(range(6, 53), key=lambda x: (f(x), x))
    s, trials = search_on(f)
    opt = s.optimum(trials)
    assert len(trials) <= 12
    assert abs(opt.value - grid_best) <= 1.0 + 1e-9, (grid_best, [t.value for t in trials])


def test_a_repeatable_rig_is_measured_once_twice_and_never_again() -> None:
    s, trials = search_on(rugged_v(20.0))
    values = [t.value for t in trials]
    assert len(values) - len(set(values)) == 1  # the one repeat that measures repeatability
    assert repeatability(trials) == 0.0 and s.optimum(trials).objective_uncertainty == 0.0


def test_near_ties_within_the_measured_noise_are_run_again_before_narrowing() -> None:
    f = rugged_v(27.0, jag=0.0)
    s, trials = search_on(f, noise=2.0, seed=3)
    values = [t.value for t in trials]
    assert len(values) - len(set(values)) >= 2  # the repeatability run and at least one tie broken
    opt = s.optimum(trials)
    assert opt.objective_uncertainty > 0.0 and opt.n_runs == len(trials) <= 12


def test_a_constraint_makes_infeasible_values_lose_to_any_feasible_one() -> None:
    f = rugged_v(20.0, jag=0.0)
    s = Search(6.0, 52.0, 0.5, 12)
    trials: list[Trial] = []
    while (v := s.next_value(trials)) is not None:
        trials.append(Trial(v, f(v), feasible=v >= 25.0))  # tracking too poor below 25 Nm
    opt = s.optimum(trials)
    assert opt.feasible and 25.0 <= opt.value <= 26.5


def test_the_next_value_is_a_function_of_the_runs_so_far_so_a_resumed_search_continues_identically() -> None:
    f = rugged_v(31.0)
    s, trials = search_on(f)
    for k in range(len(trials)):
        assert Search(6.0, 52.0, 0.5, 12).next_value(trials[:k]) == trials[k].value
