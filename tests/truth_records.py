"""Records of a hidden truth for the identification tests and benchmark.

The plant runs the truth's model under the nominal controller (ppam_core.simulate with a plant
override), seen through non-ideal sensors: the 4096-count encoder, the controller's filtered
velocity, and on the pressures 3 mbar noise and a 12-bit converter.
"""

from __future__ import annotations

import math

import numpy as np

from ppam_core.config import load_config
from ppam_core.identification.menu import with_values
from ppam_core.identification.record import Record
from ppam_core.params import plant_params
from ppam_core.simulate import COL, simulate

TRUTH = {"model.pendulum.m1_kg": 5.327 * 1.08, "model.pendulum.friction_nms": 0.08,
         "model.pneumatics.polytropic_n": 1.25, "model.pneumatics.dead_volume_ml": 12.0,
         "model.pneumatics.valve_c_scale[2]": 0.75}  # muscle 1's exhaust pair A: weak (partly blocked)
ENCODER_RAD = 2.0 * math.pi / 4096
PRESSURE_LSB_BAR = 20.0 / 4096 / 0.7  # 12 bits over +-10 V, 0.7 V/bar (hardware.sim_rig.SensorModel)


def measured_rows(sets: list[str], truth: dict[str, float], seed: int = 1):
    cfg = load_config(None, sets)
    plant_cfg = with_values(cfg, truth)
    rows = simulate(cfg, plant=plant_params(plant_cfg)).records.copy()
    rng = np.random.default_rng(seed)
    rows[:, COL["theta_rad"]] = np.floor(rows[:, COL["theta_rad"]] / ENCODER_RAD + 0.5) * ENCODER_RAD
    for c in ("p1_bar", "p2_bar"):
        noisy = rows[:, COL[c]] + rng.normal(0.0, 0.003, rows.shape[0])
        rows[:, COL[c]] = np.round(noisy / PRESSURE_LSB_BAR) * PRESSURE_LSB_BAR
    return cfg, rows


def as_record(name: str, cfg, rows: np.ndarray) -> Record:
    return Record(name, cfg, rows[:, COL["t_s"]].copy(), rows[:, COL["theta_rad"]].copy(), rows[:, COL["p1_bar"]].copy(),
                  rows[:, COL["p2_bar"]].copy(), rows[:, COL["m1_inlet_a"]:COL["m2_exhaust_b"] + 1].astype(np.int64))


