"""The simulated rig's hidden truth (issue 12 §1): only the SimRig's plant sees it."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import pytest

from hardware.sim_rig import SimRig
from ppam_core import plant as pl
from ppam_core.config import ConfigError, load_config
from ppam_core.controller import holding_pressures_bar
from ppam_core.params import plant_params, resolve
from ppam_core.truth import parse_truth
from server.runs.storage import RunStore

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
    return subprocess.run([sys.executable, "-m", "server.cli.main", *args, "--data", str(data), "--json"],
                          capture_output=True, text=True, timeout=120)


def test_ppam_run_with_a_truth_records_its_sha256_and_never_its_values(tmp_path):
    truth = tmp_path / "truth.toml"
    truth.write_text(TRUTH)
    done = _ppam("run", "--truth", str(truth), "--set", "run.duration_s=1", "--set", "energy.start_s=0.5",
                 data=tmp_path)
    assert done.returncode == 0, done.stderr
    run = RunStore.in_dir(tmp_path, readonly=True).get_run(json.loads(done.stdout)["run_id"])
    assert run.versions["sim_truth_sha256"] == hashlib.sha256(TRUTH.encode()).hexdigest()
    assert run.config["model"]["pendulum"]["friction_nms"] == 0.0
    assert run.config["model"]["pneumatics"]["polytropic_n"] == 1.4


def test_truth_with_the_card_backend_exits_2(tmp_path):
    truth = tmp_path / "truth.toml"
    truth.write_text(TRUTH)
    done = _ppam("run", "--backend", "nidaq", "--truth", str(truth), data=tmp_path)
    assert done.returncode == 2 and "--truth" in done.stderr and done.stdout == ""
