"""The simulated rig's hidden truth: only the SimRig's plant sees it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hardware.sim_rig import SimRig
from ppam_core import plant as pl
from ppam_core.config import ConfigError, load_config
from ppam_core.controller import holding_pressures_bar
from ppam_core.params import plant_params, resolve
from ppam_core.truth import parse_truth

TRUTH = """
[model.pendulum]
m1_kg = 5.75
friction_nms = 0.08

[model.pneumatics]
polytropic_n = 1.25
dead_volume_ml = 12.0
"""


def test_truth_plant_runs_the_truth_values_and_the_controller_keeps_the_configured_model():
    cfg = load_config()
    rig = SimRig(cfg, truth=parse_truth(TRUTH))
    prm = rig.plant.prm
    assert prm.friction_nms == 0.08 and prm.pneu.n == 1.25
    assert prm.joint.dead_volume_m3 == pytest.approx(12e-6)
    assert prm.inertia_kgm2 == pytest.approx(5.75 * 0.40**2 + 1.483 * (0.769 * 0.45) ** 2 + 0.0362)
    # the configured model's plant is the nominal one: the truth did not leak into it
    assert plant_params(cfg).friction_nms == 0.0
    # start: held at the trajectory's start by the controller's (nominal) delta-p pressures (SPEC §6)
    p1, p2 = holding_pressures_bar(resolve(cfg).controller, rig.plant.y[pl.THETA])
    assert (rig.plant.y[pl.P1] - 1e5) * 1e-5 == pytest.approx(p1)
    assert (rig.plant.y[pl.P2] - 1e5) * 1e-5 == pytest.approx(p2)


@pytest.mark.parametrize("text, named", [
    ("[model.pendulum]\nm1_kg = 99\n", "model.pendulum.m1_kg"),
    ("[model.pneumatics]\nno_such_key = 1\n", "model.pneumatics.no_such_key"),
    ("[controller]\nkp = 1\n", "controller"),
])
def test_a_bad_truth_is_refused_naming_the_key(text, named):
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        parse_truth(text)


def _ppam(*args, data):
    return subprocess.run([sys.executable, "-m", "server.cli.launch", *args, "--data", str(data), "--json"],
                          capture_output=True, text=True, timeout=120)


def test_truth_with_the_card_backend_exits_2(tmp_path):
    truth = tmp_path / "truth.toml"
    truth.write_text(TRUTH)
    done = _ppam("run", "--backend", "nidaq", "--truth", str(truth), data=tmp_path)
    assert done.returncode == 2 and "--truth" in done.stderr and done.stdout == ""
