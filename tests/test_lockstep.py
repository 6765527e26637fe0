"""Simulations in lockstep lanes (ppam_core/lockstep.py): each lane is its own simulation, equal
to `simulate` of its configuration to rounding, with the same valve commands sample by sample,
whatever its neighbours do; lanes only share a batch when they share the plant and the grid."""

from __future__ import annotations

import numpy as np
import pytest

from ppam_core import plant as pl
from ppam_core.config import PLANT_STEP_S, load_config, with_updates
from ppam_core.lockstep import LANES, MIN_BATCH, simulate_many
from ppam_core.params import plant_params
from ppam_core.records import SIGNAL_COLUMNS
from ppam_core.simulate import SimulationResult, simulate
from ppam_core.studies.runs import SimTask, run_simulation, run_simulations
from ppam_core.studies.sweep import sweep_config

ROUNDING = 1e-9  # relative: kernels fuse multiply-adds differently (ppam_core/jit.py)


@pytest.fixture(scope="module")
def base():
    return load_config(None, ["run.duration_s=2", "energy.start_s=0.5"])


def _assert_same_run(lane: SimulationResult, alone: SimulationResult) -> None:
    assert np.array_equal(lane.records[:, SIGNAL_COLUMNS], alone.records[:, SIGNAL_COLUMNS])  # every valve command
    scale = np.maximum(np.abs(alone.records).max(axis=0), 1e-12)
    assert np.max(np.abs(lane.records - alone.records) / scale) < ROUNDING
    np.testing.assert_allclose(lane.accumulators, alone.accumulators, rtol=ROUNDING, atol=1e-18)
    np.testing.assert_allclose(lane.air_drawn_kg, alone.air_drawn_kg, rtol=ROUNDING, atol=1e-18)
    assert lane.rms_error_deg == pytest.approx(alone.rms_error_deg, rel=ROUNDING)


def test_every_lane_equals_its_own_simulation_to_rounding(base):
    configs = [sweep_config(base, f, ps) for f in (1.5, 2.25) for ps in (6.0, 10.0, 14.0, 20.0, 30.0, 40.0, 52.0)]
    configs += [with_updates(base, {"trajectory": {"frequency_hz": 1.8}}), base]  # online p_s (3.13)
    assert len(configs) == LANES
    for lane, cfg in zip(simulate_many(configs), configs, strict=True):
        _assert_same_run(lane, simulate(cfg))


def test_configurations_with_different_plants_run_in_batches_of_their_own(base):
    weak = with_updates(base, {"model": {"pneumatics": {"valve_c_scale": [1, 1, 0.75, 0.75, 1, 1, 1, 1],
                                                        "leak_c": [0.3, 0.0]}}})
    configs = [sweep_config(c, 2.0, ps) for ps in range(8, 8 + 2 * MIN_BATCH, 2) for c in (base, weak)]
    results = simulate_many(configs)  # two padded batches, interleaved in the input
    for lane, cfg in zip(results, configs, strict=True):
        assert lane.config is cfg
        _assert_same_run(lane, simulate(cfg))
    assert results[0].energy.as_dict() != results[1].energy.as_dict()  # the weak valves did act


def test_a_lane_whose_angle_moves_far_in_one_stage_takes_the_library_sine(base):
    cfg = with_updates(base, {"run": {"duration_s": 0.1}, "energy": {"start_s": 0.0}})
    spinning = pl.initial_state(plant_params(cfg), 0.1, 1.0, 1.0)
    # h * omega at the half step 30 times the rotation series' range (where it would be off by 1e-8):
    # that lane falls back to libm
    spinning[pl.OMEGA] = 30 * pl.ROTATION_SERIES_MAX_RAD / (0.5 * PLANT_STEP_S)
    lanes = simulate_many([cfg] * LANES, [None] * (LANES - 1) + [spinning])
    _assert_same_run(lanes[-1], simulate(cfg, initial_state=spinning))
    _assert_same_run(lanes[0], simulate(cfg))


def test_fewer_simulations_than_a_batch_is_worth_run_alone_bit_for_bit(base):
    configs = [sweep_config(base, 2.0, ps) for ps in (10.0, 20.0, 30.0, 40.0, 50.0)][:MIN_BATCH - 1]
    for got, cfg in zip(simulate_many(configs), configs, strict=True):
        assert np.array_equal(got.records, simulate(cfg).records)


def test_study_points_from_lanes_equal_single_runs_also_from_a_displaced_closed_start(base):
    tasks = [SimTask(sweep_config(base, 1.75, ps), keep_records=True, displaced_closed_start=displaced)
             for ps in range(10, 10 + 4 * MIN_BATCH, 4) for displaced in (False, True)]
    for got, task in zip(run_simulations(tasks), tasks, strict=True):
        alone = run_simulation(task)
        assert got.total("valve_in_ms") == alone.total("valve_in_ms")
        assert got.total("exergy_in_j") == pytest.approx(alone.total("exergy_in_j"), rel=ROUNDING)
        np.testing.assert_array_equal(got.records[:, SIGNAL_COLUMNS], alone.records[:, SIGNAL_COLUMNS])
