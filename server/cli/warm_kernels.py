"""Compile every numba kernel into its on-disk cache (ppam_core/jit.py): a short offline
simulation (plant, controller, energy), a few ticks of the real-time loop on the simulated rig
(its warm-up, the leak and flow-estimate kernels) and the procedures' kernels. `make setup`
runs it once after installing, so that neither the first `ppam serve` nor the test suite pays
the compile (~25 s of CPU); later calls load the cache in about a second.

    python -m server.cli.warm_kernels
"""

from __future__ import annotations


def warm_kernels() -> None:
    from hardware.calibration import nominal_calibration
    from hardware.channel_map import load_channel_map
    from hardware.rig_io import RigIO
    from hardware.sim_rig import SimRig
    from ppam_core.config import load_config
    from ppam_core.controller import Controller
    from ppam_core.params import resolve
    from ppam_core.studies.runs import load_kernels as load_simulator_kernels
    from server.control.rig_service import rig_interlock
    from server.control.rt_loop import run_experiment
    from server.control.valve_test import load_kernels as load_procedure_kernels

    load_simulator_kernels()
    cfg = load_config(sets=["run.duration_s=0.1", "energy.start_s=0.0"])
    rp = resolve(cfg)
    rig = SimRig(cfg)
    io = RigIO(rig, rig_interlock(rig, cfg), nominal_calibration(load_channel_map()))
    run_experiment(io, Controller(rp.controller), rp, 10, on_chunk=lambda *chunk: None)
    load_procedure_kernels()


if __name__ == "__main__":
    warm_kernels()
