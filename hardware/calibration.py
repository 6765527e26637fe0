"""Pressure-sensor calibration (§2.3.2): per channel a linear fit of the amplifier's volts
against known absolute pressures, residuals reported, stored as JSON in the data directory."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hardware.channel_map import ChannelMap

CALIBRATION_FILE = "calibration.json"
# The reference pressures of a calibration, bar abs: the working range, below the 4 bar abs clamp.
DEFAULT_PRESSURES_BAR_ABS = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5)


@dataclass(frozen=True)
class ChannelCalibration:
    """volts = offset_v + sensitivity_v_per_bar * p_abs_bar."""

    offset_v: float
    sensitivity_v_per_bar: float

    def bar_abs(self, volts: float) -> float:
        return (volts - self.offset_v) / self.sensitivity_v_per_bar

    def volts(self, p_abs_bar: float) -> float:
        return self.offset_v + self.sensitivity_v_per_bar * p_abs_bar


@dataclass(frozen=True)
class ChannelFit:
    muscle: int
    calibration: ChannelCalibration
    pressures_bar_abs: tuple[float, ...]
    volts: tuple[float, ...]
    residuals_bar: tuple[float, ...]  # known minus fitted pressure at each point
    max_abs_residual_bar: float
    rms_residual_bar: float

    def as_dict(self) -> dict:
        d = asdict(self)
        d["calibration"] = asdict(self.calibration)
        return d


def fit_channel(muscle: int, pressures_bar_abs: list[float] | np.ndarray, volts: list[float] | np.ndarray) -> ChannelFit:
    """Least-squares line through (p, V); at least two distinct pressures are needed."""
    p = np.asarray(pressures_bar_abs, dtype=float)
    v = np.asarray(volts, dtype=float)
    if p.shape != v.shape or p.size < 2 or np.ptp(p) <= 0.0:
        raise ValueError(f"muscle {muscle}: need >= 2 distinct known pressures with one voltage each, got {p.size}")
    sensitivity, offset = np.polyfit(p, v, 1)
    if sensitivity <= 0.0:
        raise ValueError(f"muscle {muscle}: voltage falls with pressure (sensitivity {sensitivity:.4g} V/bar): check wiring")
    cal = ChannelCalibration(float(offset), float(sensitivity))
    residuals = p - (v - offset) / sensitivity
    return ChannelFit(
        muscle, cal, tuple(map(float, p)), tuple(map(float, v)), tuple(map(float, residuals)),
        float(np.max(np.abs(residuals))), float(np.sqrt(np.mean(residuals**2))),
    )


@dataclass(frozen=True)
class Calibration:
    muscle1: ChannelCalibration
    muscle2: ChannelCalibration
    source: str  # "nominal (channel map ...)" or the calibration file

    def channel(self, muscle: int) -> ChannelCalibration:
        return self.muscle1 if muscle == 1 else self.muscle2


def nominal_calibration(cm: ChannelMap) -> Calibration:
    c1, c2 = cm.pressure_for(1), cm.pressure_for(2)
    return Calibration(
        ChannelCalibration(c1.offset_v, c1.sensitivity_v_per_bar),
        ChannelCalibration(c2.offset_v, c2.sensitivity_v_per_bar),
        f"nominal (channel map '{cm.name}')",
    )


def fits_summary(fits: list[ChannelFit]) -> dict:
    """What `ppam calibrate --json` prints per channel (and the dashboard's calibration panel shows)."""
    return {f"muscle{f.muscle}": {
        "offset_v": f.calibration.offset_v, "sensitivity_v_per_bar": f.calibration.sensitivity_v_per_bar,
        "residuals_bar": list(f.residuals_bar), "max_abs_residual_bar": f.max_abs_residual_bar} for f in fits}


def save_calibration(data_dir: Path, fits: list[ChannelFit], backend: str) -> Path:
    data_dir.mkdir(parents=True, exist_ok=True)
    path = data_dir / CALIBRATION_FILE
    doc = {"created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "backend": backend,
           "channels": {f"muscle{f.muscle}": f.as_dict() for f in fits}}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=2))
    tmp.replace(path)  # atomic: a crash never leaves half a calibration
    return path


def load_calibration(data_dir: Path, fallback: Calibration) -> Calibration:
    """The stored calibration, channel by channel over the fallback (the channel map's nominal)."""
    path = data_dir / CALIBRATION_FILE
    if not path.exists():
        return fallback
    doc = json.loads(path.read_text())
    chans = doc.get("channels", {})

    def pick(muscle: int) -> ChannelCalibration:
        entry = chans.get(f"muscle{muscle}")
        if entry is None:
            return fallback.channel(muscle)
        return ChannelCalibration(**entry["calibration"])

    return Calibration(pick(1), pick(2), str(path))
