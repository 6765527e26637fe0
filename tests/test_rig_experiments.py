"""`ppam study rig-experiments`: §4.3's experiments on the physical pendulum, simulated
under its conditions. One reduced run of the study (about 20 simulations) serves every test."""

from __future__ import annotations

import numpy as np
import pytest

from ppam_core.config import load_config, with_updates
from ppam_core.studies.free_oscillation import linearised_hz
from ppam_core.studies.rig_experiments import (
    GainTrial,
    choose_gains,
    experiment_config,
    rig_conditions,
    run_rig_experiments,
)
from ppam_core.studies.runs import SimTask, idle_intervals_s, run_simulation
from server.studies.output import write_study

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def base():
    return load_config()


@pytest.fixture(scope="module")
def study(base):
    return run_rig_experiments(base, gain_kp=(400.0,), gain_kd=(10.0, 40.0), frequencies_hz=(1.75,),
                               ps_range_nm=(19.0, 25.0, 3.0), amplitudes_deg=(5.0, 10.0))


def test_free_swing_frequencies_are_within_8_percent_of_the_thesis_rig(study):
    """Figure 4.21 (L1514): about 1.4 / 1.75 / 2.0 Hz at 10 / 19 / 30 Nm on the rig."""
    assert [f.ps_nm for f in study.free_swings] == [10.0, 19.0, 30.0]
    for f in study.free_swings:
        assert abs(f.measured_hz - f.thesis_hz) / f.thesis_hz < 0.08, f


def test_unfiltered_velocity_keeps_the_valves_wide_open_and_the_filter_fixes_it(study):
    """L1405: without the filter 'most of the time the 4 outlet or 2 inlet valves are opened';
    L1444: with it and retuned gains the valve action drops greatly."""
    unfiltered, _, retuned = study.velocity
    assert not unfiltered.filtered and retuned.filtered
    assert unfiltered.full_valves_fraction > 0.5
    assert retuned.full_valves_fraction < 0.05
    assert unfiltered.velocity_noise_rms_deg_s > 2 * retuned.velocity_noise_rms_deg_s
    assert unfiltered.valve_total_ms > 5 * retuned.valve_total_ms


def test_gains_are_retuned_by_the_rule_of_l1444(study):
    """Stable, tracking no worse than the untuned gains, least valve action (L1444)."""
    by_pair = {(g.kp, g.kd): g for g in study.gains}
    chosen, untuned = by_pair[(study.kp, study.kd)], by_pair[(study.untuned_kp, study.untuned_kd)]
    assert (study.kp, study.kd) == (400.0, 10.0)  # the grid of the fixture: kd 10 or 40
    assert chosen.rms_error_deg <= untuned.rms_error_deg and chosen.valve_total_ms < untuned.valve_total_ms
    unstable = GainTrial(800.0, 5.0, 40.0, 80.0, 1.0, 1.0)
    assert choose_gains([unstable, untuned], untuned) == untuned
    with pytest.raises(ValueError, match="tracks within"):
        choose_gains([unstable], untuned)


def test_our_optimum_sits_where_our_model_swings_at_the_trajectory_frequency(study, base):
    """Why Table 4.5 differs: the optimum is where the closed-muscle natural frequency matches
    the 1.75 Hz trajectory; in our model that takes more p_s than on the rig (19 Nm swings at
    1.64 Hz here, at 1.75 Hz there)."""
    row = study.table45[0]
    assert row.frequency_hz == 1.75 and row.thesis is not None
    assert row.ps_optimal_exergy_nm > row.thesis[0][1]  # above the rig's 19 Nm
    assert linearised_hz(base, row.ps_optimal_exergy_nm) == pytest.approx(1.75, rel=0.03)
    assert linearised_hz(base, 19.0) < 1.75 * 0.96


def test_figure_4_20_our_optimum_needs_less_valve_action_in_the_thesis_window(study):
    windows = {w.ps_nm: w for w in study.valve_windows}
    ours = study.table45[0].ps_optimal_exergy_nm
    assert windows[ours].window_valve_ms_both < windows[30.0].window_valve_ms_both


def test_rig_experiments_write_json_markdown_and_every_figure(study, tmp_path):
    paths = write_study("rig-experiments", study, tmp_path)
    names = {p.name for p in paths}
    assert {"rig-experiments.json", "rig-experiments.md", "fig_4_15_unfiltered_velocity.png",
            "fig_4_16_filtered_velocity.png", "fig_4_17_tracking.png", "fig_4_18_initial_trajectory.png",
            "fig_4_19_optimal_ps.png",
            "fig_4_20_valve_action.png", "fig_4_21_free_swing.png"} <= names
    for p in paths:
        if p.suffix == ".png":
            assert p.read_bytes().startswith(PNG_MAGIC), p
    md = (tmp_path / "rig-experiments.md").read_text()
    assert "| 1.75 |" in md and "| 19 |" in md  # ours beside the thesis's experimental optimum


def test_idle_intervals_are_the_stretches_without_an_open_valve():
    t = np.arange(10) * 0.002
    opened = np.array([1, 0, 0, 0, 1, 1, 0, 0, 1, 0])
    assert np.allclose(idle_intervals_s(t, opened), [(0.002, 0.008), (0.012, 0.016), (0.018, 0.020)])


def test_wide_table_4_4_levels_below_2_5_bar_flatten_the_1_5_hz_valley(base):
    """The explanation of our 1.5 Hz row of Table 4.5: there the muscles stay below 2.5 bar abs,
    where Table 4.4's dead zone is ±40/60 mbar, and the exergy is flat over 8-22 Nm; with its
    ≥ 2.5 bar levels (±25/30) at every pressure 14 Nm again needs far less than 22 Nm
    (with the retuned gains of the full study)."""
    rig = rig_conditions(base, 300.0, 10.0)
    tight = with_updates(rig, {"controller": {"bangbang": {
        "table": "custom", "a_mbar": -120, "b_mbar": -30, "c_mbar": -25, "d_mbar": 25, "e_mbar": 30, "f_mbar": 120}}})
    ex = {(name, ps): run_simulation(SimTask(experiment_config(cfg, 1.5, ps))).total("exergy_in_j")
          for name, cfg in (("4.4", rig), ("tight", tight)) for ps in (14.0, 22.0)}
    assert ex[("tight", 14.0)] < 0.7 * ex[("tight", 22.0)]
    assert ex[("4.4", 14.0)] > 1.5 * ex[("tight", 14.0)]


def test_the_chirp_with_online_ps_under_rig_conditions_tracks_better_and_switches_less(study):
    constant, online = study.chirp
    assert (constant.ps_mode, online.ps_mode) == ("constant", "online")
    assert online.rms_error_deg < constant.rms_error_deg
    assert online.valve_total_ms < constant.valve_total_ms
    assert online.ps_mean_nm > constant.ps_mean_nm  # the online p_s follows the rising frequency up
