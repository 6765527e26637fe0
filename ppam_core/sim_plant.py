"""The simulated rig's write, compiled: the supply and vent valves applied to the effective
signals, the plant advanced by one loop period (ppam_core/plant.py's `advance`), and an injected
leak, in one kernel call per tick.

The plant's parameters are bound once per plant (`PlantBinding`: the PlantParams tuple as a
flat float64 array, ppam_core/flat.py, with the plant's own state arrays): passed as a tuple,
every field was converted on every call (~4.4 us of each write)."""

from __future__ import annotations

import numpy as np

from ppam_core.config import ExperimentConfig
from ppam_core.flat import flatten, unflattener
from ppam_core.jit import kernel
from ppam_core.params import plant_params
from ppam_core.plant import Plant, advance
from ppam_core.signals import EXHAUST_SIGNALS, INLET_SIGNALS, N_SIGNALS
from ppam_core.valve_model import apply_leak

plant_from = unflattener(plant_params(ExperimentConfig()))


class PlantBinding:
    """`prm` (the flattened PlantParams), the plant's `y` and `active` (its own arrays: the
    write advances them), `eff` (the signals issued, a work array), delay_steps, step_s."""

    def __init__(self, plant: Plant):
        self.prm = flatten(plant.prm)
        self.y, self.active = plant.y, plant.active
        self.eff = np.zeros(N_SIGNALS, dtype=np.int64)
        self.delay_steps, self.step_s = int(plant.delay_steps), float(plant.step_s)


@kernel()
def sim_write_kernel(prm_flat, y, active, eff, commanded, delay_steps: int, step_s: float, supply: bool, vent: bool,
                     n_steps: int, leak1_c_m3_s_pa: float, leak2_c_m3_s_pa: float, period_s: float) -> None:
    """Issue `commanded` through the supply valve (closed: the inlets have no source) and the
    vent valve (open: a full exhaust set per muscle), integrate n_steps, then the leak."""
    prm = plant_from(prm_flat)
    for i in range(N_SIGNALS):
        eff[i] = commanded[i]
    if not supply:
        for i in INLET_SIGNALS:
            eff[i] = 0
    if vent:
        for i in EXHAUST_SIGNALS:
            eff[i] = 1
    advance(y, active, eff, delay_steps, n_steps, step_s, prm)
    if leak1_c_m3_s_pa > 0.0 or leak2_c_m3_s_pa > 0.0:
        apply_leak(y, prm.pneu, prm.joint, leak1_c_m3_s_pa, leak2_c_m3_s_pa, period_s)


def sim_write(b: PlantBinding, commanded: np.ndarray, supply: bool, vent: bool, n_steps: int, leak1_c_m3_s_pa: float,
              leak2_c_m3_s_pa: float, period_s: float) -> None:
    sim_write_kernel(b.prm, b.y, b.active, b.eff, commanded, b.delay_steps, b.step_s, supply, vent, n_steps,
                     leak1_c_m3_s_pa, leak2_c_m3_s_pa, period_s)
