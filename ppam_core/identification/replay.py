"""Replaying a record's valve commands through the plant, window by window (multiple shooting).

A closed-loop record replayed open-loop drifts: a small model error changes the phase, the
controller in the record reacted to the real motion, not to the simulated one. So the record is
cut into short windows, and each window restarts the plant from the measured state: angle and
velocity from a local cubic fit of the encoder angle (Savitzky-Golay), pressures as measured.
The air temperature is not measured: it carries over from the previous window's simulation
(293 K at the record's start, SPEC §6), the air mass follows from the gas law (3.19).
Inside a window the valves follow the recorded signals with the valve delay (SPEC §5), exactly
as the plant saw them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ppam_core import plant as pl
from ppam_core.config import PLANT_STEP_S
from ppam_core.identification.record import Record
from ppam_core.jit import long_kernel
from ppam_core.joint import muscle_geometry
from ppam_core.plant import PlantParams
from ppam_core.pneumatics import R_AIR, T_ATM_K
from ppam_core.signals import N_SIGNALS

SMOOTHING_SAMPLES = 21  # 40 ms at 2 ms: many encoder counts, short against a 2 Hz period


@dataclass(frozen=True)
class WindowStarts:
    starts: np.ndarray  # (w,) sample index of each window's first sample
    states: np.ndarray  # (w, 4): theta rad, omega rad/s, p1, p2 Pa absolute


def window_starts(rec: Record) -> WindowStarts:
    from scipy.signal import savgol_filter  # here, not at import: scipy.signal costs every process ~1 s to load

    starts = rec.window_starts()
    ts = rec.config.controller.sample_time_s
    n = min(SMOOTHING_SAMPLES, rec.samples - (1 - rec.samples % 2))
    theta = savgol_filter(rec.theta_rad, n, 3, mode="interp")
    omega = savgol_filter(rec.theta_rad, n, 3, deriv=1, delta=ts, mode="interp")
    atm_pa = rec.config.model.pneumatics.atm_bar_abs * 1e5
    states = np.column_stack([
        theta[starts], omega[starts], atm_pa + rec.p1_bar[starts] * 1e5, atm_pa + rec.p2_bar[starts] * 1e5,
    ])
    return WindowStarts(starts, np.ascontiguousarray(states))


@long_kernel()
def replay_kernel(pp: PlantParams, signals, starts, states, substeps: int, delay_steps: int, step_s: float, out) -> None:
    """out[k] = simulated (theta rad, p1 bar gauge, p2 bar gauge) at each sample k."""
    n = signals.shape[0]
    y = np.zeros(pl.STATE_SIZE)
    active = np.zeros(N_SIGNALS, dtype=np.int64)
    temp = np.full(2, T_ATM_K)
    atm = pp.pneu.atm_pa
    n_w = starts.shape[0]
    for w in range(n_w):
        k0 = starts[w]
        k1 = starts[w + 1] if w + 1 < n_w else n
        y[pl.THETA] = states[w, 0]
        y[pl.OMEGA] = states[w, 1]
        for m in range(2):
            v = muscle_geometry(states[w, 0], pp.joint, m + 1)[3]
            y[pl.P1 + m] = states[w, 2 + m]
            y[pl.M1 + m] = states[w, 2 + m] * v / (R_AIR * temp[m])  # (3.19)
        for j in range(N_SIGNALS):
            active[j] = signals[k0 - 1, j] if k0 > 0 else 0
        for k in range(k0, k1):
            out[k, 0] = y[pl.THETA]
            out[k, 1] = (y[pl.P1] - atm) * 1e-5
            out[k, 2] = (y[pl.P2] - atm) * 1e-5
            pl.advance(y, active, signals[k], delay_steps, substeps, step_s, pp)
        for m in range(2):
            v = muscle_geometry(y[pl.THETA], pp.joint, m + 1)[3]
            if y[pl.M1 + m] > 0.0:
                temp[m] = y[pl.P1 + m] * v / (y[pl.M1 + m] * R_AIR)


def replay(rec: Record, starts: WindowStarts, pp: PlantParams, valve_delay_s: float) -> np.ndarray:
    """(n, 3): the simulated angle and gauge pressures of the record, window by window."""
    substeps = int(round(rec.config.controller.sample_time_s / PLANT_STEP_S))
    delay = int(round(valve_delay_s / PLANT_STEP_S))
    out = np.zeros((rec.samples, 3))
    replay_kernel(pp, rec.signals, starts.starts, starts.states, substeps, delay, PLANT_STEP_S, out)
    return out
