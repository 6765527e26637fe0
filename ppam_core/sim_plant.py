"""The simulated rig's write, compiled: the supply and vent valves applied to the effective
signals, the plant advanced by one loop period (ppam_core/plant.py's `advance`), and an injected
leak, in one kernel call per tick.

The plant's parameters are bound once per plant (a `PlantBinding`, a numba structref holding
the PlantParams tuple as it is, with the plant's state arrays): passed as a tuple, every field
of PlantParams was converted on every call (~4.4 us of each write)."""

from __future__ import annotations

import numpy as np
from numba.core import types
from numba.experimental import structref

from ppam_core.jit import kernel
from ppam_core.plant import Plant, PlantParams, advance
from ppam_core.signals import EXHAUST_SIGNALS, INLET_SIGNALS, N_SIGNALS
from ppam_core.valve_model import apply_leak


@structref.register
class PlantBindingType(types.StructRef):
    def preprocess_fields(self, fields):  # noqa: ANN001, ANN201 - numba's signature
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class PlantBinding(structref.StructRefProxy):
    """prm (PlantParams), y (the plant's state), active (the signals in effect), eff (the
    signals issued, work array), delay_steps, step_s."""


structref.define_proxy(PlantBinding, PlantBindingType, ("prm", "y", "active", "eff", "delay_steps", "step_s"))


@kernel()
def _bind(prm, y, active, eff, delay_steps, step_s):  # noqa: ANN001, ANN202
    return PlantBinding(prm, y, active, eff, delay_steps, step_s)


def bind_plant(plant: Plant) -> PlantBinding:
    """The plant's parameters and arrays (its own `y` and `active`: the binding writes them)."""
    return _bind(plant.prm, plant.y, plant.active, np.zeros(N_SIGNALS, dtype=np.int64), int(plant.delay_steps),
                 float(plant.step_s))


@kernel()
def sim_write(b, commanded, supply: bool, vent: bool, n_steps: int, leak1_c_m3_s_pa: float,
              leak2_c_m3_s_pa: float, period_s: float) -> None:
    """Issue `commanded` through the supply valve (closed: the inlets have no source) and the
    vent valve (open: a full exhaust set per muscle), integrate n_steps, then the leak."""
    eff = b.eff
    for i in range(N_SIGNALS):
        eff[i] = commanded[i]
    if not supply:
        for i in INLET_SIGNALS:
            eff[i] = 0
    if vent:
        for i in EXHAUST_SIGNALS:
            eff[i] = 1
    advance(b.y, b.active, eff, b.delay_steps, n_steps, b.step_s, b.prm)
    if leak1_c_m3_s_pa > 0.0 or leak2_c_m3_s_pa > 0.0:
        prm: PlantParams = b.prm
        apply_leak(b.y, prm.pneu, prm.joint, leak1_c_m3_s_pa, leak2_c_m3_s_pa, period_s)
