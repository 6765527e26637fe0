"""Compile every numba kernel into its on-disk cache (ppam_core/jit.py): a short offline
simulation (plant, controller, energy), a few ticks of the real-time loop on the simulated rig
(its warm-up, the leak and flow-estimate kernels), the procedures' kernels, and what the
studies and the identification call from Python (the calculated p_s of (3.13), the linearised
frequency of the free oscillation, the chirp's stiffness course, the replay of a record, a valve
test's expected slope). `make setup`
runs it once after installing, so that neither the first `ppam serve` nor the test suite pays
the compile (25–56 s of CPU, with the host); later calls load the cache in 2–3 s.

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
    from server.control.programs import run_experiment
    from server.control.rig_service import rig_interlock
    from server.control.valve_test import load_kernels as load_procedure_kernels

    load_simulator_kernels()
    cfg = load_config(sets=["run.duration_s=0.1", "energy.start_s=0.0"])
    rp = resolve(cfg)
    rig = SimRig(cfg)
    io = RigIO(rig, rig_interlock(rig, cfg), nominal_calibration(load_channel_map()))
    run_experiment(io, Controller(rp.controller), rp, 10, on_chunk=lambda *chunk: None)
    load_procedure_kernels()
    _warm_studies_and_identification()


def _warm_studies_and_identification() -> None:
    # Each of these compiled at its first use otherwise: in the first dashboard that showed the
    # Control tab, the first study, the first identification (in the test suite, ~20 s of CPU,
    # in several processes at once when they started together).
    import numpy as np

    from ppam_core.config import load_config
    from ppam_core.identification.record import record_from_columns
    from ppam_core.identification.replay import WindowStarts, replay
    from ppam_core.params import calculated_ps_for, resolve
    from ppam_core.records import COLUMNS
    from ppam_core.simulate import simulate
    from ppam_core.studies.chirp import chirp_config, stiffness_course
    from ppam_core.studies.free_oscillation import linearised_hz
    from server.control.plans import ValveTestPlan
    from server.control.valve_test import expected_slope_bar_s

    cfg = load_config(sets=["run.duration_s=1.6", "energy.start_s=0.0"])  # the shortest record identified: 3 windows
    rp = resolve(cfg)
    calculated_ps_for(cfg)
    expected_slope_bar_s(rp, ValveTestPlan(muscle=1, signal="inlet_a"), 1.5, 0.0)  # a valve test's verdict
    linearised_hz(cfg, 30.0)
    stiffness_course(chirp_config(cfg, "online"), sample_time_s=1.0)
    rec = record_from_columns("warm-up", COLUMNS, simulate(cfg).records, cfg)
    # Each window starts from the pendulum at rest at atmospheric pressure: the replay's own types
    # without window_starts' smoothing, whose scipy.signal costs every process that warms up ~1 s.
    starts = rec.window_starts()
    at_rest = np.tile([0.0, 0.0, rp.plant.pneu.atm_pa, rp.plant.pneu.atm_pa], (starts.size, 1))
    replay(rec, WindowStarts(starts, at_rest), rp.plant, cfg.model.pneumatics.valve_delay_s)


if __name__ == "__main__":
    warm_kernels()
