"""Identification procedures: what each records, and that the user's settings win."""

from __future__ import annotations

import argparse

import numpy as np

from ppam_core.config import load_config
from ppam_core.simulate import COL, simulate
from server.cli.rig import _procedure_config
from server.control.procedures import PROCEDURES


def test_vented_release_opens_every_exhaust_and_closes_the_inlets():
    cfg = load_config(None, ["run.duration_s=1.5", "energy.start_s=0.5", "trajectory.release_s=1",
                             "trajectory.release_valves='vented'"])
    rec = simulate(cfg).records
    after = rec[rec[:, COL["t_s"]] >= 1.0]
    for m in (1, 2):
        assert np.all(after[:, COL[f"m{m}_exhaust_a"]] == 1) and np.all(after[:, COL[f"m{m}_exhaust_b"]] == 1)
        assert np.all(after[:, COL[f"m{m}_inlet_a"]] == 0) and np.all(after[:, COL[f"m{m}_inlet_b"]] == 0)
    # vented muscles sit at the atmosphere (air comes back in through the exhausts, SPEC §5):
    # no muscle torque left, gravity, inertia and friction alone
    late = rec[rec[:, COL["t_s"]] >= 1.3]
    assert np.max(np.abs(late[:, COL["p1_bar"]])) < 0.01 and np.max(np.abs(late[:, COL["p2_bar"]])) < 0.01


def test_a_procedure_preset_yields_to_the_users_set():
    args = argparse.Namespace(config=None, set=["run.duration_s=3"])
    cfg = _procedure_config(args, PROCEDURES["closed-oscillation"][0])
    assert cfg.run.duration_s == 3.0
    assert cfg.trajectory.release_s == 2.0 and cfg.trajectory.release_valves == "closed"
