"""The rig service: the real-time loop, the process that owns the rig, its client, procedures."""
