"""A valve's conductance from its valve test: the test stores every tick as a run that
`ppam identify` replays, the pulsed valve's C is fitted against the nominal with a verdict, and
C and b fitted from choked flow only are flagged.

The simulated rig runs a hidden truth (tests/truth_records.py's weak valve: muscle 1's exhaust
pair A at 0.75 of its conductance; or a rig whose valves all have C = 21 and b = 0.35) behind
non-ideal pressure sensors (3 mbar noise and a 12-bit converter). Expected values are the truth's.
"""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from truth_records import TRUTH

from hardware.calibration import nominal_calibration
from hardware.channel_map import load_channel_map
from hardware.rig_io import RigIO
from hardware.sim_rig import SensorModel, SimRig
from ppam_core.config import load_config
from ppam_core.identification.fit import identify
from ppam_core.identification.menu import parse_keys
from ppam_core.identification.record import VALVE_TEST_WINDOW_S, record_from_columns
from ppam_core.params import resolve
from ppam_core.records import COL, COLUMNS, SIGNAL_COLUMNS
from ppam_core.truth import PlantTruth
from server.cli.main import main
from server.control.errors import ProcedureTripped
from server.control.executor import Executor
from server.control.plans import ValveTestPlan
from server.control.rig_service import RigService, rig_interlock
from server.control.valve_test import run_valve_test
from server.runs.document import load_run_document
from server.runs.identification_records import run_records, valve_test_conductance
from server.runs.storage import RunStore

CFG = load_config()
TWELVE_BIT = SensorModel(adc_lsb_v=20.0 / 4096)  # the AT-MIO-16E-10's converter on +-10 V
WEAK = "model.pneumatics.valve_c_scale[2]"  # muscle 1 exhaust_a


def truth_rig(model: dict) -> SimRig:
    return SimRig(CFG, truth=PlantTruth(model, "test"), sensors=(TWELVE_BIT, TWELVE_BIT))


@pytest.fixture(scope="module")
def weak_valve_test(tmp_path_factory):
    """The weak valve's test through the rig service, as `ppam valve-test` runs it."""
    data = tmp_path_factory.mktemp("valvefit")
    scale = [1.0] * 8
    scale[2] = TRUTH[WEAK]
    svc = RigService(truth_rig({"pneumatics": {"valve_c_scale": scale}}), data).start()
    try:
        result = svc.valve_test(1, "exhaust_a", config=CFG)
    finally:
        svc.shutdown()
    return data, result


def test_a_valve_test_is_stored_as_a_run_that_identify_replays(weak_valve_test, capsys):
    data, result = weak_valve_test
    store = RunStore.in_dir(data, readonly=True)
    run = store.get_run(result["run_id"])
    assert run.status == "done" and run.summary["kind"] == "valve_test"
    assert run.summary["valve_test"]["signal"] == "exhaust_a" and "samples" not in run.summary["valve_test"]
    rows = store.read_samples(result["run_id"])
    # the pulses are in it, on the pulsed signal's column, as many ticks as the plan's (5 x 20 ms at 2 ms)
    assert rows[:, COL["m1_exhaust_a"]].sum() >= 5 * 10
    rec = run_records(data, [result["run_id"]])[0]
    assert rec.window_s == VALVE_TEST_WINDOW_S and rec.samples == rows.shape[0]
    rc = main(["identify", "--run", str(result["run_id"]), "--data", str(data), "--params", WEAK, "--workers", "1",
               "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert abs(json.loads(out.out)["parameters"][WEAK]["value"] - TRUTH[WEAK]) <= 0.05 * TRUTH[WEAK]
    # a run like the others, its every tick timed by the executor like a run's: the report shows the loop
    from server.runs.report_pdf import loop_figure  # here: matplotlib costs every test worker ~0.9 s to import

    doc = load_run_document(store, result["run_id"])
    assert np.isfinite(doc.compute_s).all() and loop_figure(doc, []) is not None
    assert run.loop["ticks"] == rows.shape[0] and result["loop"]["ticks"] == rows.shape[0]


def test_the_weak_valves_conductance_from_its_valve_test_is_within_5_percent_of_the_truth(weak_valve_test):
    data, result = weak_valve_test
    c = valve_test_conductance(data, result)
    truth_c = CFG.model.pneumatics.valve_c * TRUTH[WEAK]  # 25 x 0.75 = 18.75 Std.l/min/bar
    assert c["key"] == WEAK and c["nominal_c_std_l_min_bar"] == 25.0
    assert abs(c["c_std_l_min_bar"] - truth_c) <= 0.05 * truth_c, c
    assert abs(c["c_std_l_min_bar"] - truth_c) <= 3.0 * c["stderr_std_l_min_bar"], c
    assert abs(c["ratio"] - TRUTH[WEAK]) <= 0.05 * TRUTH[WEAK]
    assert c["verdict"] == "weak" and c["tolerance"] == 0.1


@pytest.fixture(scope="module")
def inlet_test_rows():
    """Muscle 1's inlet A tested on a rig whose valves have C = 21 and b = 0.35 (nominal 25, 0.3)."""
    rig = truth_rig({"pneumatics": {"valve_c": 21.0, "valve_b": 0.35}})
    io = RigIO(rig, rig_interlock(rig, CFG), nominal_calibration(load_channel_map()))
    plan = ValveTestPlan(muscle=1, signal="inlet_a", pulses=6)  # 6: the pulses alone fill the 0.6 s a fit needs
    r = run_valve_test(Executor(io), resolve(CFG), plan, 0.002, threading.Event())
    first_pulse = int(round(r["samples"]["t_s"][0] / 0.002)) - 1  # the row of the first pulse tick
    return r["outcome"].records, first_pulse


def test_c_and_b_from_choked_flow_only_flag_b_and_an_unchoked_part_separates_them(inlet_test_rows):
    rows, first_pulse = inlet_test_rows
    pulses = rows[first_pulse - 5:]
    # choked throughout by the truth (3.18a): only the inlet opens, and the muscle stays below b x supply
    assert set(np.flatnonzero(pulses[:, SIGNAL_COLUMNS].sum(axis=0))) == {0}
    assert (pulses[:, COL["p1_bar"]] + 1.0).max() < 0.35 * 7.0
    keys = parse_keys("model.pneumatics.valve_c,model.pneumatics.valve_b")

    def fit(part):
        part = part.copy()
        part[:, COL["t_s"]] -= part[0, COL["t_s"]]
        rec = record_from_columns("inlet test", COLUMNS, part, CFG, window_s=VALVE_TEST_WINDOW_S)
        result = identify([rec], keys, CFG)
        return {p.key: p for p in result.parameters}, result.warnings

    choked, warnings = fit(pulses)
    b = choked["model.pneumatics.valve_b"]
    assert not b.identifiable and b.stderr == float("inf")
    assert any("valve_b" in w for w in warnings), warnings
    assert abs(choked["model.pneumatics.valve_c"].value - 21.0) <= 0.05 * 21.0  # C alone is what choked flow shows
    # the whole test: its preset vents the muscle through the exhausts, subsonic (1 bar / 1.5-2.5 bar > b)
    both, warnings = fit(rows)
    c, b = both["model.pneumatics.valve_c"], both["model.pneumatics.valve_b"]
    assert c.identifiable and b.identifiable, warnings
    assert abs(c.value - 21.0) <= 0.05 * 21.0 and abs(c.value - 21.0) <= 3.0 * c.stderr
    assert abs(b.value - 0.35) <= 3.0 * b.stderr


def test_a_valve_test_the_interlock_trips_is_stored_as_an_aborted_run_with_its_ticks(tmp_path):
    rig = SimRig(CFG)
    rig.faults.stuck_open, rig.faults.stuck_closed = {0}, {2, 3}  # muscle 1 fills and cannot vent: overpressure
    svc = RigService(rig, tmp_path).start()
    try:
        with pytest.raises(ProcedureTripped):
            svc.valve_test(1, "exhaust_a", config=CFG)
    finally:
        svc.shutdown()
    store = RunStore.in_dir(tmp_path, readonly=True)
    (run,) = store.list_runs()
    assert run.status == "aborted" and run.summary["kind"] == "valve_test"
    assert run.stop["reason"] == "overpressure" and "interlock tripped" in run.summary["valve_test"]["error"]
    rows = store.read_samples(run.id)
    assert rows.shape[0] > 10 and (rows[:, COL["p1_bar"]] + 1.0).max() > 4.0  # it kept the rise to the trip
