"""Controller pieces (SPEC §7, §9) and the one-controller-everywhere property."""

import math

import numpy as np
import pytest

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
    from scipy import signal  # here: scipy.signal costs each test worker 0.7 s to import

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


def test_gains_changed_during_a_run_act_on_the_error_integral_kept_so_far():
    # Trajectory held at 0 (amplitude 0), ideal velocity 0, the angle held at 0.01 rad: after n
    # samples of 2 ms the error integral is -0.01 * 0.002 * n by hand (SPEC §7: rectangle rule,
    # updated before use), and T = -(D u + M_g sin theta) with u = kp e + kd (0 - 0) + ki * integral.
    cfg = load_config(sets=["trajectory.amplitude_deg=0", "controller.ki=0", "controller.ps_mode='constant'"])
    cp = resolve(cfg).controller
    kept, unchanged = Controller(cp), Controller(cp)
    for k in range(100):
        for c in (kept, unchanged):
            c.step(k * 0.002, 0.01, 0.0, 2.2, 2.2)
    kept.set_gains(cp.kp, cp.kd, 50.0)
    for c in (kept, unchanged):
        c.step(100 * 0.002, 0.01, 0.0, 2.2, 2.2)
    integral = -0.01 * 0.002 * 101
    # the same proportional and gravity parts: only the integral term, on the whole history, differs
    delta = kept.output().torque_des_nm - unchanged.output().torque_des_nm
    assert delta == pytest.approx(-cp.inertia_hat * 50.0 * integral, rel=1e-9)
    assert kept.params.kp == cp.kp and kept.params.ki == 50.0


def test_desired_pressures_stay_within_clamp():
    result = simulate(load_config(sets=["controller.ps_nm=45", "trajectory.amplitude_deg=15"]))
    for col in ("p1_des_bar", "p2_des_bar"):
        values = result.column(col)
        assert values.min() >= 0.0 and values.max() <= 3.0


def test_free_oscillation_closes_every_valve_after_release():
    result = simulate(load_config(sets=["trajectory.release_s=3.0", "run.duration_s=5", "energy.start_s=3.0"]))
    after = result.column("t_s") >= 3.0
    signals = result.records[after][:, SIGNAL_COLUMNS]
    assert signals.sum() == 0
    assert result.energy.table(False)["air_in_mg"]["total"] == 0.0


def test_leaving_the_fitted_contraction_range_is_reported():
    calm = simulate(load_config(sets=["run.duration_s=3"]))
    assert calm.warnings() == []
    wide = simulate(load_config(sets=["run.duration_s=3", "trajectory.amplitude_deg=10", "model.joint.eps_c_pct=30"]))
    assert any("extrapolating" in w for w in wide.warnings())
