"""The experiment's compiled tick on the rig: one kernel call per tick does the controller step,
the valve-exclusivity gate, the record row (its torque included) and, on a rig that measures
no flow (the card), the estimated air and exergy.

Its parameters are bound once, at the program's start, in an `ExperimentBinding` (a numba
structref): passing the parameter NamedTuples to a kernel converts every field on every call
(the controller's 59 cost ~8 us), passing the binding costs one pointer. The binding holds the
tuples as they are, so it follows any field added to them. Its arrays (the controller's state,
outputs and signals, the flow accumulators) are the caller's, allocated before the first tick.
"""

from __future__ import annotations

import numpy as np
from numba.core import types
from numba.experimental import structref

from ppam_core.controller import ControllerParams, controller_step
from ppam_core.gating import close_conflicting_inlets
from ppam_core.jit import kernel
from ppam_core.joint import JointParams, muscle_geometry
from ppam_core.plant import joint_torque_nm
from ppam_core.pneumatics import PneumaticParams
from ppam_core.records import fill_record
from ppam_core.valve_model import accumulate_estimated_flows


@structref.register
class ExperimentBindingType(types.StructRef):
    def preprocess_fields(self, fields):  # noqa: ANN001, ANN201 - numba's signature
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class ExperimentBinding(structref.StructRefProxy):
    """cp (ControllerParams), joint (the plant's JointParams: the record's torque), pneu (for the
    flow estimate), state, out, signals (the controller's arrays), acc (8 estimated
    accumulators), atm_bar, period_s, estimate_flows."""

    def set_controller(self, cp: ControllerParams) -> None:
        """New controller parameters (gains changed during a run); the state is kept."""
        _set_controller(self, cp)


FIELDS = ("cp", "joint", "pneu", "state", "out", "signals", "acc", "atm_bar", "period_s", "estimate_flows")
structref.define_proxy(ExperimentBinding, ExperimentBindingType, FIELDS)


@kernel()
def _bind(cp, joint, pneu, state, out, signals, acc, atm_bar, period_s, estimate_flows):  # noqa: ANN001, ANN202
    return ExperimentBinding(cp, joint, pneu, state, out, signals, acc, atm_bar, period_s, estimate_flows)


@kernel()
def _set_controller(b, cp) -> None:  # noqa: ANN001
    b.cp = cp


def bind_experiment(cp: ControllerParams, joint: JointParams, pneu: PneumaticParams, state: np.ndarray,
                    out: np.ndarray, signals: np.ndarray, acc: np.ndarray, atm_bar: float, period_s: float,
                    estimate_flows: bool) -> ExperimentBinding:
    """The binding, converted once (a cached kernel builds it)."""
    return _bind(cp, joint, pneu, state, out, signals, acc, float(atm_bar), float(period_s), bool(estimate_flows))


@kernel(inline="always")
def _record(b, rows, k: int, t_s: float, theta_rad: float, omega_rad_s: float, p1_abs_bar: float, p2_abs_bar: float,
            written) -> None:
    p1 = p1_abs_bar - b.atm_bar
    p2 = p2_abs_bar - b.atm_bar
    _, t1, _, _, _ = muscle_geometry(theta_rad, b.joint, 1)
    _, t2, _, _, _ = muscle_geometry(theta_rad, b.joint, 2)
    fill_record(rows[k], t_s, theta_rad, omega_rad_s, p1, p2, joint_torque_nm(p1, p2, t1, t2), b.out, written)
    if b.estimate_flows:
        accumulate_estimated_flows(b.pneu, p1_abs_bar * 1e5, p2_abs_bar * 1e5, written, b.period_s, b.acc)


@kernel()
def experiment_tick(b, rows, k: int, t_s: float, theta_rad: float, omega_rad_s: float, p1_abs_bar: float,
                    p2_abs_bar: float) -> None:
    """One tick of the experiment: b.signals the gated signals to write, rows[k] its record."""
    controller_step(b.cp, b.state, t_s, theta_rad, omega_rad_s, p1_abs_bar, p2_abs_bar, b.out, b.signals)
    close_conflicting_inlets(b.signals)
    _record(b, rows, k, t_s, theta_rad, omega_rad_s, p1_abs_bar, p2_abs_bar, b.signals)


@kernel()
def experiment_record(b, rows, k: int, t_s: float, theta_rad: float, omega_rad_s: float, p1_abs_bar: float,
                      p2_abs_bar: float, written) -> None:
    """rows[k] of a tick that wrote `written` without a controller step (the interlock had
    tripped, or the operator stopped): the controller's outputs as they were."""
    _record(b, rows, k, t_s, theta_rad, omega_rad_s, p1_abs_bar, p2_abs_bar, written)
