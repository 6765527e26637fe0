"""A recorded experiment as identification sees it: measured angle and pressures, the valve
signals as written to the rig, and the configuration it ran with."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ppam_core.config import ConfigError, ExperimentConfig
from ppam_core.signals import N_SIGNALS, SIGNAL_NAMES

CHANNELS = ("t_s", "theta_rad", "p1_bar", "p2_bar")
WINDOW_S = 0.5  # multiple shooting: each window restarts from the measured state
# A valve test is under a second of fast pressure steps (0.1-0.2 bar per 20 ms pulse) with the
# pendulum swinging freely: restarting every 0.2 s keeps the replay's drift (angle, air
# temperature) out of the conductance. With 0.5 s windows the fitted C of a 0.75 valve was
# 0.3 % low on four seeds, 4 standard errors; with 0.2 s it scattered around the truth within them.
VALVE_TEST_WINDOW_S = 0.2
MIN_WINDOWS = 3
# Pressure sensor floor (SPEC §11: CPC100AFC ~20 mbar accuracy, ~3 mbar noise on our channels);
# a measured noise below it would only mean the channel was quiet.
PRESSURE_SIGMA_FLOOR_BAR = 0.002


@dataclass(frozen=True)
class Record:
    name: str
    config: ExperimentConfig  # the model and sample time it ran with
    t_s: np.ndarray
    theta_rad: np.ndarray  # measured (encoder)
    p1_bar: np.ndarray  # measured, gauge
    p2_bar: np.ndarray
    signals: np.ndarray  # (n, 8) int64, as written to the rig at each sample
    window_s: float = WINDOW_S  # multiple shooting window (a valve test's is shorter: VALVE_TEST_WINDOW_S)

    @property
    def samples(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        return self.samples * self.config.controller.sample_time_s

    def window_starts(self) -> np.ndarray:
        w = max(2, int(round(self.window_s / self.config.controller.sample_time_s)))
        return np.arange(0, self.samples - 1, w, dtype=np.int64)

    def noise_sigmas(self) -> tuple[float, float, float]:
        """(theta rad, p1 bar, p2 bar) measurement noise: the encoder's quantisation (q/sqrt 12)
        for the angle, and for each pressure the robust spread of its second difference
        (white noise of sigma gives sigma*sqrt(6) there; the signal's own curvature at 2 ms is
        far smaller except at valve switches, which the median ignores)."""
        q = 2.0 * math.pi / self.config.sensors.encoder_counts_per_rev
        sig = [q / math.sqrt(12.0)]
        for p in (self.p1_bar, self.p2_bar):
            d2 = np.diff(p, 2)
            mad = float(np.median(np.abs(d2 - np.median(d2)))) * 1.4826
            sig.append(max(mad / math.sqrt(6.0), PRESSURE_SIGMA_FLOOR_BAR))
        return sig[0], sig[1], sig[2]


def record_from_columns(name: str, columns: Sequence[str], rows: np.ndarray, cfg: ExperimentConfig,
                        needs: Sequence[str] = CHANNELS, window_s: float = WINDOW_S) -> Record:
    """From a table in ppam_core.simulate.COLUMNS naming (a stored run, a data.csv)."""
    index = {c: i for i, c in enumerate(columns)}
    wanted = list(dict.fromkeys(["t_s", *needs]))
    if "valves" in wanted:
        wanted.remove("valves")
        wanted += list(SIGNAL_NAMES)
    missing = [c for c in wanted if c not in index]
    if missing:
        raise ConfigError([f"{name}: lacks the channels {', '.join(missing)} that the chosen parameters need"])
    n = rows.shape[0]
    ts = cfg.controller.sample_time_s

    def col(c: str) -> np.ndarray:
        return np.ascontiguousarray(rows[:, index[c]], dtype=np.float64) if c in index else np.zeros(n)

    t = col("t_s")
    if n >= 2 and not np.allclose(np.diff(t), ts, rtol=1e-6, atol=1e-9):
        raise ConfigError([f"{name}: samples are not {ts * 1e3:g} ms apart (controller.sample_time_s)"])
    signals = np.zeros((n, N_SIGNALS), dtype=np.int64)
    for j, c in enumerate(SIGNAL_NAMES):
        if c in index:
            signals[:, j] = np.rint(rows[:, index[c]]).astype(np.int64)
    rec = Record(name, cfg, t, col("theta_rad"), col("p1_bar"), col("p2_bar"), signals, window_s)
    need_s = MIN_WINDOWS * window_s
    if rec.duration_s < need_s:
        raise ConfigError([f"{name}: {rec.duration_s:.2f} s is too short: identification needs at least "
                           f"{need_s:g} s ({MIN_WINDOWS} windows of {window_s:g} s)"])
    return rec
