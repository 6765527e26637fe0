"""The thesis's own numbers (Meira y Duran 2005, chapter 4), for side-by-side comparison.

These are the printed values of the source, not our results; studies compute theirs and the
report puts both next to each other.
"""

from __future__ import annotations

# Table 4.2: per period, 2 Hz, 5 deg; quantity -> {muscle1, muscle2, total}
TABLE_4_2: dict[float, dict[str, dict[str, float]]] = {
    16.0: {
        "air_in_mg": {"muscle1": 120.1, "muscle2": 107.9, "total": 228.0},
        "air_out_mg": {"muscle1": 111.4, "muscle2": 116.6, "total": 228.0},
        "exergy_in_j": {"muscle1": 19.7, "muscle2": 17.7, "total": 37.4},
        "exergy_out_j": {"muscle1": 6.8, "muscle2": 7.0, "total": 13.8},
        "valve_in_ms": {"muscle1": 39.8, "muscle2": 36.0, "total": 75.8},
        "valve_out_ms": {"muscle1": 134.4, "muscle2": 141.8, "total": 276.2},
    },
    32.0: {
        "air_in_mg": {"muscle1": 21.7, "muscle2": 13.9, "total": 35.6},
        "air_out_mg": {"muscle1": 14.1, "muscle2": 22.1, "total": 36.2},
        "exergy_in_j": {"muscle1": 3.6, "muscle2": 2.3, "total": 5.9},
        "exergy_out_j": {"muscle1": 1.4, "muscle2": 2.1, "total": 3.5},
        "valve_in_ms": {"muscle1": 7.7, "muscle2": 4.9, "total": 12.6},
        "valve_out_ms": {"muscle1": 10.5, "muscle2": 16.7, "total": 27.2},
    },
}

# Figure 4.7 (p_s = 32 Nm, L1251/L1261): muscle 1 takes no valve action in these stretches (s),
# and its pressure error peaks at 59 mbar near 4.75 s, inside the dead zone (L1263)
FIGURE_4_7_IDLE_S = ((4.29, 4.91), (2.45, 3.51))
FIGURE_4_7_ERROR_MBAR = (4.75, 59.0)
# Figure 4.3 (perfect model, 2 Hz, p_s = 20 Nm): muscle 1 idle between 0.708 and 0.826 s (L1213)
FIGURE_4_3_IDLE_S = (0.708, 0.826)

# Table 4.3: frequency (Hz) -> (calculated p_s, simulated optimal p_s) in Nm
TABLE_4_3: dict[float, tuple[float, float]] = {
    1.5: (12.6, 12.5),
    1.75: (21.4, 21.0),
    2.0: (31.7, 31.0),
    2.25: (43.2, 42.5),
}

# Figure 4.21 (physical pendulum, 1.75 Hz trajectory, released after 10 s): p_s (Nm) -> base
# frequency (Hz) of the first two free periods, as read from the text of §4.3.2.2.
FIGURE_4_21_HZ: dict[float, float] = {10.0: 1.4, 19.0: 1.75, 30.0: 2.0}

# Table 4.5 (physical pendulum, 5 deg): frequency (Hz) -> ((experimental optimal p_s, lowest
# and highest of the printed value, "29-30" at 2 Hz), calculated p_s, simulated optimal p_s), Nm
TABLE_4_5: dict[float, tuple[tuple[float, float], float, float]] = {
    1.5: ((12.0, 12.0), 12.6, 12.5),
    1.75: ((19.0, 19.0), 21.4, 21.0),
    2.0: ((29.0, 30.0), 31.7, 31.0),
}

# §4.2.1.1: the erroneous model of Figures 4.1-4.2 (fractional deviations)
ROBUSTNESS_DEVIATION = {"inertia": 0.10, "cog": 0.075, "mass": 0.05, "force": 0.05}

# §4.2.2.2 simulation 3: chirp 1.5 -> 2 Hz against a constant p_s of 21 Nm
CHIRP_CONSTANT_PS_NM = 21.0
