"""The studies of chapter 4.2: what the thesis concludes must hold for our model too.

Real simulations with small grids, so the file runs in well under a minute.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from ppam_core.config import load_config
from ppam_core.joint import muscle_geometry
from ppam_core.params import joint_params
from ppam_core.records import COLUMNS
from ppam_core.studies.chirp import run_chirp
from ppam_core.studies.executor import guided_chunk_sizes, map_tasks
from ppam_core.studies.free_oscillation import measured_frequency_hz, run_free_oscillation
from ppam_core.studies.robustness import run_robustness
from ppam_core.studies.sweep import ps_grid_nm, run_sweep
from ppam_core.studies.table42 import run_table42


@pytest.fixture(scope="module")
def base():
    return load_config()


@pytest.fixture(scope="module")
def sweep_2hz_and_175hz(base):
    return run_sweep(base, [1.75, 2.0], ps_grid_nm(18, 40, 2))


# ---- sweep (Figure 4.8, Table 4.3) ----------------------------------------------------------

def test_ps_grid_includes_its_stop_value():
    assert ps_grid_nm(6, 52, 1) == [float(p) for p in range(6, 53)]
    assert ps_grid_nm(30, 31, 0.5) == [30.0, 30.5, 31.0]


@pytest.mark.parametrize("start, stop, step", [(6, 52, 0), (10, 5, 1), (6, 52, -1)])
def test_ps_grid_refuses_an_empty_or_endless_range(start, stop, step):
    with pytest.raises(ValueError):
        ps_grid_nm(start, stop, step)


def test_sweep_minimum_exergy_lies_near_calculated_ps(sweep_2hz_and_175hz):
    for fs in sweep_2hz_and_175hz.frequencies:
        # grid step 2 Nm: the optimum must be one of the grid points next to OUR calculated p_s
        assert abs(fs.ps_optimal_exergy_nm - fs.ps_calculated_nm) <= 2.0, fs.frequency_hz
        assert abs(fs.ps_optimal_valve_nm - fs.ps_calculated_nm) <= 2.0, fs.frequency_hz


def test_sweep_optimal_ps_rises_with_frequency(sweep_2hz_and_175hz):
    low, high = sweep_2hz_and_175hz.frequencies
    assert low.frequency_hz < high.frequency_hz
    assert low.ps_optimal_exergy_nm < high.ps_optimal_exergy_nm
    assert low.ps_calculated_nm < high.ps_calculated_nm


def test_sweep_exergy_at_optimum_is_several_times_below_the_grid_edges(sweep_2hz_and_175hz):
    for fs in sweep_2hz_and_175hz.frequencies:
        exergy = [r.exergy_in_j for r in fs.rows]
        assert min(exergy) * 3 < max(exergy[0], exergy[-1])


def test_sweep_at_2_25_hz_runs_into_the_4_bar_clamp_before_the_calculated_ps(base):
    """Our calculated p_s at 2.25 Hz (47.6 Nm) needs a mean gauge pressure above 3 bar: the
    delta-p unit clamps, so the measured optimum sits lower, where the clamp starts to bite."""
    fs = run_sweep(base, [2.25], [38.0, 42.0, 46.0]).frequencies[0]
    clamped = [r.pressure_clamped_fraction for r in fs.rows]
    assert clamped[0] == 0.0 and clamped[0] < clamped[1] < clamped[2]
    t1_nm_per_bar = muscle_geometry(0.0, joint_params(base), 1)[1]
    assert fs.ps_calculated_nm / t1_nm_per_bar > base.controller.pressure_max_bar  # mean pressure alone


def test_sweep_json_has_the_design_shape(sweep_2hz_and_175hz):
    doc = sweep_2hz_and_175hz.to_json()
    assert set(doc) == {"frequencies", "pressure_max_bar", "floor_margin_j"} and doc["pressure_max_bar"] == 3.0
    for entry in doc["frequencies"]:
        assert {"frequency_hz", "ps_calculated_nm", "ps_optimal_exergy_nm", "ps_optimal_valve_nm", "rows"} <= set(entry)
        lo, hi = entry["ps_floor_nm"]
        assert lo <= entry["ps_optimal_exergy_nm"] <= hi
        assert [r["ps_nm"] for r in entry["rows"]] == ps_grid_nm(18, 40, 2)
        row = entry["rows"][0]
        assert row["valve_total_ms"] == pytest.approx(row["valve_in_ms"] + row["valve_out_ms"])
        assert all(isinstance(v, float) for v in row.values())


# ---- executors --------------------------------------------------------------------------------

def _square(x: int) -> int:
    return x * x


@pytest.mark.processes  # a pool of worker processes
def test_map_tasks_keeps_order_and_reports_every_task_on_each_kind_of_executor():
    items = list(range(23))
    expected = [x * x for x in items]
    seen: list[tuple[int, int]] = []
    assert map_tasks(None, _square, items, lambda n, total: seen.append((n, total)), chunk_size=5) == expected
    assert sum(n for n, _ in seen) == 23 and {t for _, t in seen} == {23}
    assert map_tasks(map, _square, items, chunk_size=4) == expected
    with ProcessPoolExecutor(max_workers=2) as pool:
        assert map_tasks(pool, _square, items) == expected
    assert map_tasks(None, _square, []) == []


def test_map_tasks_refuses_an_object_that_cannot_run_tasks():
    with pytest.raises(TypeError, match="executor"):
        map_tasks(42, _square, [1, 2])


def test_chunks_shrink_to_single_tasks_so_no_worker_waits_long_for_the_last():
    sizes = guided_chunk_sizes(235, 2)
    assert sizes[:3] == [59, 44, 33]  # half of what is left per worker: 235/4, 176/4, 132/4 rounded up
    assert sum(sizes) == 235 and sizes == sorted(sizes, reverse=True) and sizes[-1] == 1
    assert guided_chunk_sizes(3, 8) == [1, 1, 1]


def test_chunks_of_a_batched_task_hold_whole_batches_of_lanes():
    sizes = guided_chunk_sizes(235, 2, quantum=16)
    assert sizes[:3] == [64, 48, 32]  # 235/4 = 58.75, 171/4, 123/4: each rounded up to a multiple of 16
    assert sum(sizes) == 235 and all(size % 16 == 0 for size in sizes[:-1]) and sizes[-1] == 235 % 16
    assert sizes == sorted(sizes, reverse=True)


@pytest.mark.processes  # a pool of worker processes
def test_sweep_is_identical_on_a_process_pool_and_in_process(base):
    # 46 runs: in process chunks of 32 and 14, on two workers 16, 16 and 14; either way the same
    # lockstep batches (chunks come in whole batches) and the same padded tail batch
    grid = ps_grid_nm(20, 42, 1)
    serial = run_sweep(base, [2.0, 2.25], grid)
    with ProcessPoolExecutor(max_workers=2) as pool:
        pooled = run_sweep(base, [2.0, 2.25], grid, pool)
    assert pooled.to_json() == serial.to_json()


# ---- table 4.2 ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def table42(base):
    return run_table42(base)


def test_table_4_2_air_and_exergy_totals_within_15_percent_of_the_thesis(table42):
    for case in table42.cases:
        for quantity in ("air_in_mg", "air_out_mg", "exergy_in_j", "exergy_out_j"):
            assert case.per_period[quantity]["total"] == pytest.approx(case.thesis[quantity]["total"], rel=0.15), (
                case.ps_nm, quantity)


def test_table_4_2_suitable_stiffness_cuts_inlet_exergy_and_valve_action(table42):
    soft, stiff = table42.cases
    assert (soft.ps_nm, stiff.ps_nm) == (16.0, 32.0)
    for quantity in ("exergy_in_j", "valve_in_ms", "valve_out_ms"):
        assert soft.per_period[quantity]["total"] > 4 * stiff.per_period[quantity]["total"], quantity


def test_thesis_table_4_2_at_32_nm_balances_per_muscle_only_with_its_outlet_columns_swapped():
    """In the regime each muscle lets out what it takes in; the printed 32 Nm columns do not."""
    from ppam_core.studies.thesis import TABLE_4_2

    t = TABLE_4_2[32.0]
    air_in, air_out = t["air_in_mg"], t["air_out_mg"]
    assert abs(air_in["muscle1"] - air_out["muscle1"]) > 7.0 and abs(air_in["muscle2"] - air_out["muscle2"]) > 7.0
    assert abs(air_in["muscle1"] - air_out["muscle2"]) < 0.41 and abs(air_in["muscle2"] - air_out["muscle1"]) < 0.41


def test_closed_muscles_at_32_nm_oscillate_near_2_hz_and_at_16_nm_well_below(table42):
    """Figure 4.4: with every valve closed the p_s = 32 Nm swing is close to the 2 Hz target."""
    freq = {}
    for ps, rec in table42.free_records.items():
        t, theta = rec[:, 0], rec[:, 1]
        freq[ps], _ = measured_frequency_hz(t, theta, periods=1)
    assert freq[32.0] == pytest.approx(2.0, abs=0.1)
    assert freq[16.0] < 1.7


def test_idle_stretches_longer_than_a_period_appear_at_our_optimum_not_at_32_nm(base):
    """L1251/L1261: at 32 Nm, ~1 Nm above the thesis's 2 Hz optimum, muscle 1 takes no valve
    action for 0.62 and 1.06 s. 32 Nm is 2 Nm below our optimum (34 Nm): there ours idles at
    most ~0.34 s; at 34 Nm for longer than a period (0.5 s), as the thesis's does."""
    from ppam_core.studies.runs import SimTask, longest_idle_s, run_simulation
    from ppam_core.studies.table42 import tracked_config

    longest = {}
    for ps in (32.0, 34.0):
        pt = run_simulation(SimTask(tracked_config(base, ps), keep_records=True))
        a, b = longest_idle_s(pt.records, 1, 0.5, count=1)[0]
        longest[ps] = b - a
    assert longest[32.0] < 0.5 < 1.0 < longest[34.0]


# ---- chirp (Figures 4.9, 4.11-4.14) ---------------------------------------------------------

@pytest.fixture(scope="module")
def chirp(base):
    return run_chirp(base, ps_errors=(-0.2, 0.2))


def test_online_ps_cuts_exhaust_valve_action_several_times_on_a_chirp(chirp):
    assert chirp.exhaust_ratio_constant_over_online > 3.0


def test_online_ps_rises_with_the_trajectory_frequency_as_in_figure_4_13(chirp):
    ps = chirp.records["online"][:, COLUMNS.index("ps_nm")]
    t = chirp.records["online"][:, COLUMNS.index("t_s")]
    early = ps[(t > 0.5) & (t < 1.0)].mean()
    late = ps[(t > 4.5) & (t < 5.0)].mean()
    assert late > early + 10.0
    # and it follows the calculated constant p_s of pure sines at the instantaneous frequency
    f_ref, ps_ref = np.array(chirp.sine_ps_curve).T
    assert early == pytest.approx(np.interp(1.5 + 0.5 * 0.75 / 5.0, f_ref, ps_ref), rel=0.1)


def test_figure_4_10_stiffness_with_the_cot_term_is_dtorque_over_dtheta(chirp, base):
    """(4.4) independently: K = dT/dtheta along the desired chirp (T the restoring torque of SPEC
    §1), by central differences of the required feed-forward torque; (4.5) drops the cot term
    and rises with the frequency."""
    from ppam_core.computed_torque import required_torque_nm
    from ppam_core.params import resolve
    from ppam_core.studies.chirp import chirp_config
    from ppam_core.trajectory import desired, phase

    cp = resolve(chirp_config(base, "online")).controller
    st = chirp.stiffness
    h = 1e-5
    checked = 0
    for i in range(0, st["t_s"].size, 97):
        t = float(st["t_s"][i])
        if abs(math.sin(phase(cp.trajectory, t)[0])) < 0.3:
            continue  # near a turning point the quotient is ill-conditioned
        (th_a, _, acc_a, _), (th_b, _, acc_b, _) = desired(cp.trajectory, t - h), desired(cp.trajectory, t + h)
        ta = required_torque_nm(cp.inertia_hat, cp.gravity_moment_hat, th_a, acc_a)
        tb = required_torque_nm(cp.inertia_hat, cp.gravity_moment_hat, th_b, acc_b)
        assert (tb - ta) / (th_b - th_a) == pytest.approx(st["with_cot"][i], rel=1e-4)
        checked += 1
    assert checked > 10
    without = st["without_cot"]
    assert without[-1] > 1.8 * without[0]  # (4.5): stiffness rises with the frequency (L1352)


def test_a_wrong_online_ps_increases_valve_action_as_in_figure_4_14(chirp):
    exact = chirp.case("online").accumulated
    for label in ("online -20 %", "online +20 %"):
        wrong = chirp.case(label).accumulated
        assert wrong["valve_out_ms"]["total"] > 2 * exact["valve_out_ms"]["total"], label


# ---- robustness (Figures 4.1-4.3) ------------------------------------------------------------

def test_tracking_copes_with_a_deviating_model(base):
    result = run_robustness(base)
    perfect, erroneous = result.cases
    assert erroneous.deviation == {"inertia": 0.10, "cog": 0.075, "mass": 0.05, "force": 0.05}
    for case in result.cases:
        assert case.rms_error_deg < 0.5 and case.max_error_deg < 1.0, case.label
    # Figure 4.2: the force-function error widens the gap between required and applied torque
    assert erroneous.torque_rms_gap_nm > perfect.torque_rms_gap_nm
    # the torque split is exact: model part + servo part = required torque
    rec = result.records["perfect model"]
    parts = result.torque_parts["perfect model"]
    assert np.allclose(parts.model_nm + parts.servo_nm, rec[:, COLUMNS.index("torque_des_nm")])


# ---- free oscillation (Figure 4.21) -----------------------------------------------------------

def test_measured_frequency_of_a_pure_sine_is_exact():
    t = np.arange(0.0, 3.0, 0.002)
    theta = 0.01 + 0.05 * np.sin(2 * np.pi * 1.7 * t + 0.3)
    freq, amplitude_deg = measured_frequency_hz(t, theta)
    assert freq == pytest.approx(1.7, rel=1e-3)
    assert amplitude_deg == pytest.approx(math.degrees(0.05), rel=1e-3)


def test_measured_frequency_is_nan_without_two_periods():
    t = np.arange(0.0, 0.5, 0.002)
    assert math.isnan(measured_frequency_hz(t, np.sin(2 * np.pi * t))[0])


def test_free_oscillation_matches_the_linearised_prediction_and_rises_with_ps(base):
    result = run_free_oscillation(base, ps_values_nm=(10.0, 19.0, 30.0), release_s=3.0, plotted_ps_nm=(19.0,))
    measured = [c.measured_hz for c in result.cases]
    assert measured == sorted(measured)
    for case in result.cases:
        assert case.measured_hz == pytest.approx(case.linearised_hz, rel=0.02), case.ps_nm
    assert set(result.records) == {19.0}
    # released at the p_s calculated for the 1.75 Hz trajectory, it swings at about 1.75 Hz
    at_calc = run_free_oscillation(base, ps_values_nm=(round(result.ps_calculated_nm, 1),), release_s=3.0,
                                   plotted_ps_nm=())
    assert at_calc.cases[0].measured_hz == pytest.approx(1.75, rel=0.02)
