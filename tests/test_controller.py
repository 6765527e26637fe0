"""Controller pieces (SPEC §7, §9) and the one-controller-everywhere property."""

import math

import numpy as np
import pytest
from scipy import signal

from ppam_core.bangbang import BangBangLevels, bangbang_update, levels_from_config
from ppam_core.config import BangBangConfig, load_config
from ppam_core.controller import Controller
from ppam_core.params import resolve, trajectory_params
from ppam_core.plant import OMEGA, P1, P2, THETA, Plant
from ppam_core.records import COL, SIGNAL_COLUMNS
from ppam_core.simulate import initial_plant_state, simulate
from ppam_core.trajectory import desired, periods_between
from ppam_core.velocity_filter import lowpass_coefficients

T41 = levels_from_config(BangBangConfig(table="4.1"))
T44 = levels_from_config(BangBangConfig(table="4.4"))


def mbar(x):
    return x * 1e-3


@pytest.mark.parametrize(
    "p_err_mbar,before,after",
    [
        (130, (0, 0), (2, 0)),   # beyond f: both inlets
        (70, (0, 0), (1, 0)),    # beyond e: one inlet
        (70, (2, 0), (2, 0)),    # between e and f: keeps two
        (55, (1, 0), (1, 0)),    # between d and e: hysteresis holds
        (55, (0, 0), (0, 0)),    # ... and keeps closed
        (45, (2, 0), (0, 0)),    # below d: inlets close
        (0, (0, 0), (0, 0)),     # dead zone
        (-55, (0, 2), (0, 2)),   # between b and c: exhaust holds
        (-55, (0, 0), (0, 0)),
        (-70, (0, 0), (0, 2)),   # beyond b: one exhaust pair
        (-130, (0, 0), (0, 4)),  # beyond a: all exhausts
        (-70, (0, 4), (0, 4)),
        (-45, (0, 4), (0, 0)),   # above c: exhausts close
        (70, (0, 4), (1, 0)),    # a jump from venting to filling closes the exhausts
    ],
)
def test_bangbang_dead_zone_and_hysteresis_table_4_1(p_err_mbar, before, after):
    assert bangbang_update(mbar(p_err_mbar), 2.0, before[0], before[1], T41) == after


def test_table_4_4_levels_switch_at_2_5_bar_abs():
    # 35 mbar: inside the low-pressure dead zone (d = 40), beyond e = 30 at high pressure.
    assert bangbang_update(mbar(35), 2.4, 0, 0, T44) == (0, 0)
    assert bangbang_update(mbar(35), 2.5, 0, 0, T44) == (1, 0)
    assert bangbang_update(mbar(-35), 2.6, 0, 0, T44) == (0, 2)


def test_inlet_and_exhaust_never_open_together():
    levels = BangBangLevels((-0.12, -0.06, -0.05, 0.05, 0.06, 0.12), (-0.12, -0.06, -0.05, 0.05, 0.06, 0.12), 2.5)
    state = (0, 0)
    rng = np.random.default_rng(1)
    for err in rng.uniform(-0.3, 0.3, 5000):
        state = bangbang_update(err, 2.0, state[0], state[1], levels)
        assert state[0] == 0 or state[1] == 0


def test_velocity_filter_coefficients_match_scipy_bilinear_with_prewarping():
    ts, fc = 0.002, 10.0
    ours = lowpass_coefficients(fc, ts)
    wa = 2 / ts * math.tan(2 * math.pi * fc * ts / 2)
    b, a = signal.bilinear([wa], [1.0, wa], fs=1 / ts)
    b, a = b / a[0], a / a[0]
    assert ours.b1 == pytest.approx(b[0], rel=1e-12)
    assert ours.b0 == pytest.approx(b[1], rel=1e-12)
    assert ours.a0 == pytest.approx(a[1], rel=1e-12)
    # and the digital filter's gain at the cut-off is exactly -3 dB (the point of pre-warping)
    _, h = signal.freqz(b, a, worN=[fc], fs=1 / ts)
    assert abs(h[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-9)


def test_sine_starts_at_rest_at_offset_plus_amplitude():
    tp = trajectory_params(load_config(sets=["trajectory.offset_deg=3", "trajectory.amplitude_deg=5"]))
    th, vel, _, omega = desired(tp, 0.0)
    assert th == pytest.approx(math.radians(8))
    assert vel == 0.0
    assert omega == pytest.approx(4 * math.pi)


def test_chirp_frequency_rises_linearly_over_the_sweep():
    tp = trajectory_params(load_config(sets=[
        "trajectory.kind='chirp'", "trajectory.frequency_hz=1.5", "trajectory.frequency_end_hz=2", "trajectory.sweep_s=10",
    ]))
    for t in (0.0, 2.5, 5.0, 10.0, 12.0):
        expected = 1.5 + 0.5 * min(t, 10.0) / 10.0
        assert desired(tp, t)[3] / (2 * math.pi) == pytest.approx(expected)
    assert periods_between(tp, 0.0, 10.0) == pytest.approx(17.5)  # mean 1.75 Hz over 10 s


def test_initial_trajectory_is_smooth_at_both_ends():
    tp = trajectory_params(load_config(sets=[
        "trajectory.initial_angle_deg=-4", "trajectory.approach_s=2", "trajectory.hold_s=1",
    ]))
    start = desired(tp, 0.0)
    assert start[0] == pytest.approx(math.radians(-4)) and start[1] == 0.0 and start[2] == 0.0
    end = desired(tp, 2.0 - 1e-9)
    assert end[0] == pytest.approx(math.radians(5), abs=1e-9)
    assert abs(end[1]) < 1e-6 and abs(end[2]) < 1e-4
    assert desired(tp, 2.5)[0] == pytest.approx(math.radians(5))
    assert desired(tp, 3.0)[1] == 0.0  # the sine starts at rest


def test_controller_object_with_plant_reproduces_the_offline_simulation():
    cfg = load_config(sets=["run.duration_s=1.0", "energy.start_s=0.5", "sensors.ideal=false"])
    offline = simulate(cfg)
    rp = resolve(cfg)
    plant = Plant(rp.plant, initial_plant_state(cfg, rp), rp.step_s, cfg.model.pneumatics.valve_delay_s)
    ctrl = Controller(rp.controller)
    ts = cfg.controller.sample_time_s
    step = 2 * math.pi / cfg.sensors.encoder_counts_per_rev
    for k in range(offline.records.shape[0]):
        theta = plant.y[THETA]
        measured = math.floor(theta / step + 0.5) * step
        signals = ctrl.step(k * ts, measured, plant.y[OMEGA], plant.y[P1] * 1e-5, plant.y[P2] * 1e-5).copy()
        row = offline.records[k]
        # Same kernels, compiled in two contexts: agreement to rounding, identical valve signals.
        assert theta == pytest.approx(row[COL["theta_rad"]], rel=1e-9, abs=1e-12)
        assert ctrl.output().p1_des_bar == pytest.approx(row[COL["p1_des_bar"]], rel=1e-9, abs=1e-12)
        assert list(signals) == list(row[SIGNAL_COLUMNS])
        plant.advance(signals, ts)


def test_gains_can_change_during_a_run_without_losing_state():
    cfg = load_config()
    ctrl = Controller(resolve(cfg).controller)
    ctrl.step(0.0, 0.08, 0.0, 2.2, 2.2)
    integral = ctrl.state.copy()
    ctrl.set_gains(500.0, 30.0, 10.0)
    assert ctrl.params.kp == 500.0 and ctrl.params.ki == 10.0
    assert np.array_equal(ctrl.state, integral)


def test_desired_pressures_stay_within_clamp():
    result = simulate(load_config(sets=["controller.ps_nm=45", "trajectory.amplitude_deg=15"]))
    for col in ("p1_des_bar", "p2_des_bar"):
        values = result.column(col)
        assert values.min() >= 0.0 and values.max() <= 3.0
