"""The rig for a backend name: the simulated rig or the NI-DAQmx card."""

from __future__ import annotations

from hardware.rig import Rig
from ppam_core.truth import PlantTruth


def make_rig(backend: str, channel_map: str | None, seed: int, truth: PlantTruth | None = None) -> Rig:
    """`truth`: the simulated rig's hidden plant model (sim only: a card's plant is the real one)."""
    if truth is not None and backend != "sim":
        raise ValueError(f"--truth needs the simulated rig (--backend sim), not '{backend}'")
    if backend == "sim":
        from hardware.sim_rig import SimRig

        return SimRig(seed=seed, truth=truth)
    if backend == "nidaq":
        from hardware.channel_map import DEFAULT_MAP, load_channel_map
        from hardware.nidaq_rig import NidaqRig, import_nidaqmx
        from hardware.owner_lock import device_lock

        cm = load_channel_map(channel_map or DEFAULT_MAP)
        claim = device_lock(cm.device).acquire()  # one process per NI device (raises InUse)
        try:
            return NidaqRig(cm, import_nidaqmx(), claim=claim)
        except BaseException:
            claim.release()
            raise
    raise ValueError(f"backend '{backend}': expected sim or nidaq")
