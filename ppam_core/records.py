"""The record layout: one row per controller sample, the same offline (`simulate`), on the
simulated rig and on the card. Named columns with units; one kernel fills a row.

Two velocity columns, because they mean different things: `omega_rad_s` is the true angular
velocity (known offline and on the simulated rig, NaN on the card), `omega_used_rad_s` the one
the controller acted on (the true one with ideal sensors, else the filtered encoder difference,
4.6-4.9). Stored runs keep their column names, so a run recorded in an older layout is read
back into this one (`to_current_layout`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ppam_core.controller import O_OMEGA_DES, O_OMEGA_USED, O_P1_DES, O_P2_DES, O_PS, O_THETA_DES, O_TORQUE_DES
from ppam_core.jit import kernel
from ppam_core.signals import N_SIGNALS, SIGNAL_NAMES


class Column(NamedTuple):
    name: str
    unit: str
    description: str


COLUMN_SPECS: tuple[Column, ...] = (
    Column("t_s", "s", "time since the run's start"),
    Column("theta_rad", "rad", "joint angle: true offline, measured (encoder) on a rig"),
    Column("omega_rad_s", "rad/s", "true angular velocity (offline, simulated rig; NaN on the card)"),
    Column("omega_used_rad_s", "rad/s", "angular velocity the controller used (true, or filtered encoder difference)"),
    Column("theta_des_rad", "rad", "desired angle"),
    Column("omega_des_rad_s", "rad/s", "desired angular velocity"),
    Column("p1_bar", "bar gauge", "pressure in muscle 1"),
    Column("p2_bar", "bar gauge", "pressure in muscle 2"),
    Column("p1_des_bar", "bar gauge", "desired pressure of muscle 1 (3.7)"),
    Column("p2_des_bar", "bar gauge", "desired pressure of muscle 2 (3.8)"),
    Column("ps_nm", "N m", "stiffness parameter p_s"),
    Column("torque_des_nm", "N m", "required restoring torque (3.5)"),
    Column("torque_nm", "N m", "muscle torque p1 t1 - p2 t2 (2.5) at the recorded angle and pressures"),
    *(Column(name, "0/1", "valve signal (an exhaust signal drives a pair of valves)") for name in SIGNAL_NAMES),
)
COLUMNS = tuple(c.name for c in COLUMN_SPECS)
COL = {name: i for i, name in enumerate(COLUMNS)}
(T_S, THETA, OMEGA, OMEGA_USED, THETA_DES, OMEGA_DES, P1, P2, P1_DES, P2_DES, PS, TORQUE_DES, TORQUE) = range(13)
SIGNAL0 = COL[SIGNAL_NAMES[0]]
SIGNAL_COLUMNS = slice(SIGNAL0, SIGNAL0 + N_SIGNALS)

# Runs stored before the layout was kept with each run (one velocity column: on a rig it held
# the velocity the controller used).
LEGACY_COLUMNS = ("t_s", "theta_rad", "omega_used_rad_s", "theta_des_rad", "omega_des_rad_s", "p1_bar", "p2_bar",
                  "p1_des_bar", "p2_des_bar", "ps_nm", "torque_des_nm", "torque_nm", *SIGNAL_NAMES)


@kernel(inline="always")
def fill_record(r, t_s: float, theta_rad: float, omega_true_rad_s: float, p1_gauge_bar: float, p2_gauge_bar: float,
                torque_nm: float, out, signals) -> None:
    """One row from the sample's measurements, the controller's outputs `out` and the signals
    written (torque_nm may be NaN, to be filled for a whole chunk at once)."""
    r[T_S] = t_s
    r[THETA] = theta_rad
    r[OMEGA] = omega_true_rad_s
    r[OMEGA_USED] = out[O_OMEGA_USED]
    r[THETA_DES] = out[O_THETA_DES]
    r[OMEGA_DES] = out[O_OMEGA_DES]
    r[P1] = p1_gauge_bar
    r[P2] = p2_gauge_bar
    r[P1_DES] = out[O_P1_DES]
    r[P2_DES] = out[O_P2_DES]
    r[PS] = out[O_PS]
    r[TORQUE_DES] = out[O_TORQUE_DES]
    r[TORQUE] = torque_nm
    for j in range(N_SIGNALS):
        r[SIGNAL0 + j] = signals[j]


def to_current_layout(rows: np.ndarray, stored_columns: tuple[str, ...]) -> np.ndarray:
    """Rows recorded with `stored_columns`, in today's COLUMNS (a column the old layout lacks is NaN)."""
    if tuple(stored_columns) == COLUMNS:
        return rows
    out = np.full((rows.shape[0], len(COLUMNS)), np.nan)
    for j, name in enumerate(stored_columns):
        if name in COL:
            out[:, COL[name]] = rows[:, j]
    return out
