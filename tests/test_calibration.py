"""Pressure calibration: linear fit per channel, residuals, stored in the data directory."""

import json

import numpy as np
import pytest

from hardware.calibration import (
    ChannelCalibration,
    fit_channel,
    load_calibration,
    nominal_calibration,
)
from hardware.channel_map import load_channel_map
from hardware.sim_rig import SensorModel, SimRig
from ppam_core.config import load_config


def test_fit_recovers_offset_and_sensitivity_and_reports_residuals():
    p = np.array([1.0, 2.0, 3.0, 4.0])
    v = 0.31 + 0.66 * p + np.array([0.001, -0.002, 0.002, -0.001])
    fit = fit_channel(1, p, v)
    assert fit.calibration.offset_v == pytest.approx(0.31, abs=0.005)
    assert fit.calibration.sensitivity_v_per_bar == pytest.approx(0.66, abs=0.003)
    assert len(fit.residuals_bar) == 4 and 0 < fit.max_abs_residual_bar < 0.01
    with pytest.raises(ValueError):
        fit_channel(1, [2.0, 2.0], [1.0, 1.1])


def test_calibrating_the_sim_rig_finds_each_channels_own_sensor(tmp_path):
    """`ppam calibrate`'s path: each known pressure held, the channels read on the rig service's
    executor (calibration_point), the fits stored and used."""
    from server.control.rig_service import RigService

    sensors = (SensorModel(0.31, 0.66, 0.002), SensorModel(0.18, 0.74, 0.002))
    svc = RigService(SimRig(load_config(), sensors=sensors), tmp_path).start()
    try:
        pressures = [1.0, 2.0, 3.0, 4.0]
        points = [svc.calibration_point(p, samples=50) for p in pressures]
        doc = svc.store_calibration(pressures, [pt["volts"] for pt in points])
    finally:
        svc.shutdown()
    assert all(pt["loop"]["ticks"] == 51 for pt in points)  # timed like any program on the executor
    for name, s in zip(("muscle1", "muscle2"), sensors, strict=True):
        assert doc["channels"][name]["offset_v"] == pytest.approx(s.offset_v, abs=0.003)
        assert doc["channels"][name]["sensitivity_v_per_bar"] == pytest.approx(s.sensitivity_v_per_bar, abs=0.002)
    path = tmp_path / "calibration.json"
    assert json.loads(path.read_text())["channels"]["muscle2"]["residuals_bar"]
    nominal = nominal_calibration(load_channel_map())
    cal = load_calibration(tmp_path, nominal)
    assert cal.muscle2.offset_v == pytest.approx(0.18, abs=0.003) and cal.source == str(path)
    assert load_calibration(tmp_path / "none", nominal) is nominal
    fit_channel(1, pressures, [pt["volts"][0] for pt in points])  # the same fit the service stored


def test_calibration_converts_both_ways():
    c = ChannelCalibration(0.25, 0.7)
    assert c.bar_abs(c.volts(3.2)) == pytest.approx(3.2)
