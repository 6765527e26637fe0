"""The experiment's compiled tick on the rig: one kernel call per tick does the controller step,
the valve-exclusivity gate, the record row (its torque included) and, on a rig that measures
no flow (the card), the estimated air and exergy.

Its parameters are bound once, at the program's start, in an `ExperimentBinding`: the
controller's and the plant's parameter tuples as flat float64 arrays (ppam_core/flat.py, which
follows any field added to them), rebuilt inside the kernel, and the arrays the tick works in
(the controller's state, outputs and signals, the flow accumulators), allocated before the
first tick. Everything a tick passes is an array or a scalar.
"""

from __future__ import annotations

import numpy as np

from ppam_core.config import ExperimentConfig
from ppam_core.controller import ControllerParams, controller_step
from ppam_core.flat import flat_size, flatten, unflattener
from ppam_core.gating import close_conflicting_inlets
from ppam_core.jit import kernel
from ppam_core.joint import muscle_geometry
from ppam_core.params import controller_params, plant_params
from ppam_core.plant import PlantParams, joint_torque_nm
from ppam_core.records import fill_record
from ppam_core.valve_model import accumulate_estimated_flows

_DEFAULT = ExperimentConfig()
controller_from = unflattener(controller_params(_DEFAULT))
plant_from = unflattener(plant_params(_DEFAULT))
CONTROLLER_SIZE = flat_size(controller_params(_DEFAULT))
PLANT_SIZE = flat_size(plant_params(_DEFAULT))


class ExperimentBinding:
    """What the experiment's tick kernels take, made once per program: `cp` and `plant` (the
    flattened ControllerParams and PlantParams), the controller's `state`, `out` and
    `signals`, `acc` (8 estimated accumulators), `atm_bar`, `period_s`, `estimate_flows`."""

    def __init__(self, cp: ControllerParams, plant: PlantParams, state: np.ndarray, out: np.ndarray,
                 signals: np.ndarray, acc: np.ndarray, atm_bar: float, period_s: float, estimate_flows: bool):
        self.cp, self.plant = flatten(cp), flatten(plant)
        if self.cp.shape != (CONTROLLER_SIZE,) or self.plant.shape != (PLANT_SIZE,):
            raise ValueError("parameter tuples of another layout than the compiled tick's")
        self.state, self.out, self.signals, self.acc = state, out, signals, acc
        self.atm_bar, self.period_s, self.estimate_flows = float(atm_bar), float(period_s), bool(estimate_flows)

    def set_controller(self, cp: ControllerParams) -> None:
        """New controller parameters (gains changed during a run), in place: the next tick
        takes them; the state is kept."""
        flatten(cp, self.cp)


@kernel(inline="always")
def _record(plant, out, acc, rows, k: int, t_s: float, theta_rad: float, omega_rad_s: float, p1_abs_bar: float,
            p2_abs_bar: float, atm_bar: float, period_s: float, estimate_flows: bool, written) -> None:
    prm = plant_from(plant)
    p1 = p1_abs_bar - atm_bar
    p2 = p2_abs_bar - atm_bar
    _, t1, _, _, _ = muscle_geometry(theta_rad, prm.joint, 1)
    _, t2, _, _, _ = muscle_geometry(theta_rad, prm.joint, 2)
    fill_record(rows[k], t_s, theta_rad, omega_rad_s, p1, p2, joint_torque_nm(p1, p2, t1, t2), out, written)
    if estimate_flows:
        accumulate_estimated_flows(prm, p1_abs_bar * 1e5, p2_abs_bar * 1e5, written, period_s, acc)


@kernel()
def experiment_tick(cp, plant, state, out, signals, acc, rows, k: int, t_s: float, theta_rad: float,
                    omega_rad_s: float, p1_abs_bar: float, p2_abs_bar: float, atm_bar: float, period_s: float,
                    estimate_flows: bool) -> None:
    """One tick of the experiment: `signals` the gated signals to write, rows[k] its record."""
    controller_step(controller_from(cp), state, t_s, theta_rad, omega_rad_s, p1_abs_bar, p2_abs_bar, out, signals)
    close_conflicting_inlets(signals)
    _record(plant, out, acc, rows, k, t_s, theta_rad, omega_rad_s, p1_abs_bar, p2_abs_bar, atm_bar, period_s,
            estimate_flows, signals)


@kernel()
def experiment_record(plant, out, acc, rows, k: int, t_s: float, theta_rad: float, omega_rad_s: float,
                      p1_abs_bar: float, p2_abs_bar: float, atm_bar: float, period_s: float, estimate_flows: bool,
                      written) -> None:
    """rows[k] of a tick that wrote `written` without a controller step (the interlock had
    tripped, or the operator stopped): the controller's outputs as they were."""
    _record(plant, out, acc, rows, k, t_s, theta_rad, omega_rad_s, p1_abs_bar, p2_abs_bar, atm_bar, period_s,
            estimate_flows, written)


def step(b: ExperimentBinding, rows: np.ndarray, k: int, t_s: float, theta_rad: float, omega_rad_s: float,
         p1_abs_bar: float, p2_abs_bar: float) -> None:
    """`experiment_tick` on the binding."""
    experiment_tick(b.cp, b.plant, b.state, b.out, b.signals, b.acc, rows, k, t_s, theta_rad, omega_rad_s,
                    p1_abs_bar, p2_abs_bar, b.atm_bar, b.period_s, b.estimate_flows)


def record_row(b: ExperimentBinding, rows: np.ndarray, k: int, t_s: float, theta_rad: float, omega_rad_s: float,
               p1_abs_bar: float, p2_abs_bar: float, written: np.ndarray) -> None:
    """`experiment_record` on the binding."""
    experiment_record(b.plant, b.out, b.acc, rows, k, t_s, theta_rad, omega_rad_s, p1_abs_bar, p2_abs_bar,
                      b.atm_bar, b.period_s, b.estimate_flows, written)
