"""The rig seen through calibration, the encoder zero and the interlock, tick by tick: the one
path from a `Rig`'s raw volts and counts to bar and radians, and from commanded signals to
gated outputs (real-time runs, valve tests and the idle monitor all use it)."""

from __future__ import annotations

import math

import numpy as np

from hardware.calibration import Calibration
from hardware.interlock import Interlock
from hardware.rig import Rig
from ppam_core.signals import N_SIGNALS, SAFE_SIGNALS


class Measurement:
    """One tick's converted inputs (refilled in place)."""

    __slots__ = ("t_s", "count", "theta_rad", "omega_rad_s", "p1_abs_bar", "p2_abs_bar", "volts", "estop", "tripped")

    def __init__(self) -> None:
        self.t_s = 0.0
        self.count = 0
        self.theta_rad = 0.0
        self.omega_rad_s = math.nan
        self.p1_abs_bar = self.p2_abs_bar = 0.0
        self.volts = np.zeros(2)
        self.estop = False
        self.tripped = False


class RigIO:
    """The rig seen through calibration, the encoder zero and the interlock: measure() then
    apply(signals), once per tick, for runs, valve tests and the idle monitor alike."""

    def __init__(self, rig: Rig, interlock: Interlock, calibration: Calibration, zero_count: int = 0):
        self.rig, self.interlock = rig, interlock
        self.set_calibration(calibration)
        self.zero_count = zero_count
        self.m = Measurement()
        self.out = np.zeros(N_SIGNALS, dtype=np.int64)
        self.closed_signals = np.zeros(N_SIGNALS, dtype=np.int64)
        self.safe_signals = np.array(SAFE_SIGNALS, dtype=np.int64)
        self.supply = False
        self.vent = True

    def set_calibration(self, calibration: Calibration) -> None:
        self.calibration = calibration
        self._c1, self._c2 = calibration.muscle1, calibration.muscle2

    def measure(self) -> Measurement:
        r = self.rig.read()
        m = self.m
        m.t_s = r.timestamp_s
        m.count = r.encoder_count
        m.theta_rad = (r.encoder_count - self.zero_count) * (2.0 * math.pi / self.rig.counts_per_rev)
        m.omega_rad_s = r.omega_rad_s
        v = r.ai_volts
        v0, v1 = v.item(0), v.item(1)  # Python floats: the calibration's arithmetic without numpy scalars
        m.volts[0] = v0
        m.volts[1] = v1
        m.p1_abs_bar = self._c1.bar_abs(v0)
        m.p2_abs_bar = self._c2.bar_abs(v1)
        m.estop = r.estop
        m.tripped = self.interlock.check(m.p1_abs_bar, m.p2_abs_bar, m.volts, r.estop, r.encoder_count, m.theta_rad,
                                         r.timestamp_s)
        return m

    def apply(self, commanded: np.ndarray) -> np.ndarray:
        """Write the gated signals (safe state if tripped, no inlet+exhaust); returns them."""
        self.supply, self.vent = self.interlock.gate(commanded, self.out)
        self.rig.write(self.out, self.supply, self.vent)
        return self.out
