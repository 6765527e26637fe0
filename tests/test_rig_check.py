"""`ppam rig-check` and its procedure (server/control/rig_check.py) on the simulated rig, healthy
and with the wiring faults it must name, and its channel step on the card (recorder double)."""

import io
import json

import nidaqmx.constants
import pytest
from doubles.fake_nidaqmx import FakeNidaqmx

from hardware.channel_map import load_channel_map
from hardware.nidaq_rig import NidaqRig
from hardware.sim_rig import SimRig
from ppam_core.config import ConfigError, build_config
from ppam_core.signals import SIGNAL_NAMES
from server.cli.main import main
from server.control.rig_service import RigService
from server.runs.storage import RunStore

RECORD_S = 2.0  # the swing's recording (the simulated hand takes 4.5/8 of it)
# Valve pulses at a 10 ms loop period: a fifth of the ticks of 2 ms, and a 200 ms watchdog that a
# loaded 2-core test machine does not trip by starving the loop thread (the watchdog stays live).
PERIOD = "controller.sample_time_s=0.01"


def service(tmp_path, rig=None, **kw):
    svc = RigService(rig or SimRig(), tmp_path, **kw)
    svc._config = build_config({"controller": {"sample_time_s": 0.01}})  # what the service's next job uses
    return svc.start()


def test_rig_check_passes_on_a_healthy_simulated_rig_and_stores_its_table(tmp_path, capsys):
    rc = main(["rig-check", "--yes", "--json", "--data", str(tmp_path), "--record-s", str(RECORD_S), "--set", PERIOD])
    doc = json.loads(capsys.readouterr().out)
    failed = [c for c in doc["checks"] if not c["pass"]]
    assert rc == 0 and doc["pass"] is True, failed
    names = [c["name"] for c in doc["checks"]]
    assert names[:6] == ["pressure 1 (simulated)", "pressure 2 (simulated)", "encoder at rest (simulated)",
                         "e-stop input (simulated)", "encoder direction", "encoder counts per revolution"]
    assert names[6:] == list(SIGNAL_NAMES)
    assert all(set(c) == {"name", "pass", "detail"} for c in doc["checks"])
    steps = doc["steps"]  # each step timed like a run: its stored run's loop summary
    assert [s["step"] for s in steps] == ["channels", "swing"] + ["valve"] * len(SIGNAL_NAMES)
    assert all({"ticks", "missed", "jitter_p99_s", "compute_p99_s"} <= set(s["loop"]) and s["loop"]["ticks"] > 0
               for s in steps)
    (event,) = [e for e in RunStore.in_dir(tmp_path, readonly=True).events(None) if e.kind == "rig_check"]
    assert event.detail["pass"] is True and event.detail["checks"] == doc["checks"]


def test_rig_check_names_swapped_valve_lines_and_a_reversed_encoder(tmp_path):
    rig = SimRig()
    rig.faults.swapped_lines.append((SIGNAL_NAMES.index("m1_inlet_a"), SIGNAL_NAMES.index("m2_inlet_a")))
    rig.faults.encoder_reversed = True
    svc = service(tmp_path, rig)
    try:
        assert all(c["pass"] for c in svc.rig_check("channels"))
        direction, cpr = svc.rig_check("swing", record_s=RECORD_S)
        swapped = svc.rig_check("valve", "m1_inlet_a")[0]
        healthy = svc.rig_check("valve", "m1_inlet_b")[0]
    finally:
        svc.shutdown()
    assert not direction["pass"] and "backwards" in direction["detail"]
    assert cpr["pass"]  # 20 deg is still 20 deg of counts, only with the wrong sign
    assert not swapped["pass"] and "moved muscle 2 instead of muscle 1" in swapped["detail"]
    assert healthy["pass"], healthy


def test_rig_check_names_an_open_pressure_wire_and_pulses_no_valve(tmp_path):
    rig = SimRig()
    rig.faults.open_wire.add(2)
    svc = service(tmp_path, rig)
    try:
        p1, p2, *_ = svc.rig_check("channels")
        valve = svc.rig_check("valve", "m2_inlet_a")[0]
    finally:
        svc.shutdown()
    assert p1["pass"] and not p2["pass"] and "open wire" in p2["detail"] and p2["name"].startswith("pressure 2")
    assert not valve["pass"] and "interlock is tripped (sensor_range)" in valve["detail"]
    assert not rig._effective[4]  # its inlet never opened


def test_declined_steps_are_skipped_failures_and_nothing_opens(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO("n\n" * 9))
    rc = main(["rig-check", "--json", "--data", str(tmp_path)])
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert rc == 1 and doc["pass"] is False
    skipped = [c["name"] for c in doc["checks"] if c["detail"] == "skipped by the operator"]
    assert skipped == ["encoder swing", *SIGNAL_NAMES]
    assert "Pulse m1_inlet_a (muscle 1, inlet valve A)" in out.err and "Go ahead? [y/N]" in out.err


def test_rig_check_on_the_card_names_its_channels(tmp_path):
    fake = FakeNidaqmx()
    fake.inputs.update({"Dev1/ai0": 0.95, "Dev1/ai1": 0.2, "Dev1/ctr0": 0.0, "Dev1/port1/line2": True})
    cm = load_channel_map("modern_x_series")
    svc = service(tmp_path, NidaqRig(cm, nidaqmx_module=fake), channel_map=cm)
    try:
        checks = {c["name"]: c for c in svc.rig_check("channels")}
    finally:
        svc.shutdown()
    assert checks["pressure 1 (Dev1/ai0)"]["pass"]  # (0.95 V - 0.25 V) / 0.7 V/bar = 1.0 bar abs
    assert not checks["pressure 2 (Dev1/ai1)"]["pass"] and "0.20 V" in checks["pressure 2 (Dev1/ai1)"]["detail"]
    assert checks["encoder at rest (Dev1/ctr0)"]["pass"] and checks["e-stop input (Dev1/port1/line2)"]["pass"]
    assert fake.task("ppam_valves_do").writes[-1][2:4] == [True, True]  # vented: exhausts open


@pytest.mark.parametrize("kw, field", [({"step": "pulse"}, "step"), ({"step": "valve", "signal": "m3_inlet_a"}, "signal"),
                                       ({"step": "swing", "swing_deg": 90.0}, "swing_deg")])
def test_a_bad_rig_check_request_names_the_field_and_runs_nothing(tmp_path, kw, field):
    rig = SimRig()
    svc = service(tmp_path, rig)
    try:
        with pytest.raises(ConfigError, match=field):
            svc.rig_check(**kw)
        assert svc._activity is None and svc._jobs.empty() and not svc.interlock.tripped
    finally:
        svc.shutdown()


def test_a_valve_step_on_the_card_pulses_its_line_on_the_sample_clock_and_reports_no_movement(tmp_path):
    """The recorder's pressures never move: the check must say so, not pass."""
    fake = FakeNidaqmx()
    fake.inputs.update({"Dev1/ai0": 0.95, "Dev1/ai1": 0.95, "Dev1/ctr0": 0.0, "Dev1/port1/line2": True})
    cm = load_channel_map("modern_x_series")
    svc = service(tmp_path, NidaqRig(cm, nidaqmx_module=fake), channel_map=cm)
    try:
        (result,) = svc.rig_check("valve", "m1_inlet_a")
    finally:
        svc.shutdown()
    assert not result["pass"] and "muscle 1 did not move" in result["detail"]
    modes = [a["sample_mode"] for c, t, a in fake.log if c == "cfg_samp_clk_timing" and t == "ppam_pressure"]
    assert modes == [nidaqmx.constants.AcquisitionType.HW_TIMED_SINGLE_POINT.value]  # the pulse ran on the card's clock
    do = fake.task("ppam_valves_do")
    assert [True, False, False, False, False, False, False, False] in do.writes  # m1_inlet_a alone
    assert do.writes[-1] == [False, False, True, True, False, False, True, True]  # ends vented (safe)
    assert all(t.timing == {"type": "on_demand"} for t in fake.tasks)
