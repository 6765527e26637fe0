"""The rig for a backend name: the simulated rig or the NI-DAQmx card."""

from __future__ import annotations

from hardware.rig import Rig


def make_rig(backend: str, channel_map: str | None, seed: int) -> Rig:
    if backend == "sim":
        from hardware.sim_rig import SimRig

        return SimRig(seed=seed)
    if backend == "nidaq":
        from hardware.channel_map import DEFAULT_MAP, load_channel_map
        from hardware.nidaq_rig import NidaqRig

        return NidaqRig(load_channel_map(channel_map or DEFAULT_MAP))
    raise ValueError(f"backend '{backend}': expected sim or nidaq")
