"""A new student's first session: with an empty JIT cache every kernel compiles, and none of
that may happen inside a watched section (a compile there stalls the loop and trips the
watchdog). Each session runs in a fresh process with its own empty numba cache; the two start
together (compiling is single-threaded: on 2 cores the pair takes the time of one)."""

import json
import os
import subprocess
import sys
import textwrap


def _env(tmp_path):
    return dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"), PPAM_DATA=str(tmp_path / "data"))


SESSION = textwrap.dedent("""
    import json, sys
    from hardware.sim_rig import SimRig
    from ppam_core.config import load_config
    from server.control.rig_service import RigService

    cfg = load_config(sets=["run.duration_s=0.3", "energy.start_s=0.1"])
    rig = SimRig(cfg)
    svc = RigService(rig, sys.argv[1]).start()
    try:
        out = {"valve": svc.valve_test(1, "inlet_a")["pass"]}
        rig.faults.leak_c_std_l_min_bar = [0.5, 0.0]
        out["leak"] = svc.leak_test(hold_s=0.5)["muscle1"]["pass"]
        out["state"] = svc.state
        out["run"] = svc.wait_run(svc.start_run(cfg), timeout=120)["status"]
    finally:
        svc.shutdown()
    print(json.dumps(out))
""")


def test_first_run_and_first_valve_test_leak_test_and_run_with_an_empty_jit_cache_do_not_trip(tmp_path):
    first_run, first_tests = tmp_path / "run", tmp_path / "tests"
    runs = subprocess.Popen(
        [sys.executable, "-m", "server.cli.main", "run", "--json", "--set", "run.duration_s=0.5", "--set", "energy.start_s=0.1"],
        env=_env(first_run), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    tests = subprocess.Popen([sys.executable, "-c", SESSION, str(first_tests / "data")], env=_env(first_tests),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run_out, run_err = runs.communicate(timeout=600)
    tests_out, tests_err = tests.communicate(timeout=600)

    assert runs.returncode == 0, run_err
    doc = json.loads(run_out)
    assert doc["loop"]["ticks"] == 250
    assert any((first_run / "numba-cache").rglob("*.nbc"))  # it really compiled from scratch

    assert tests.returncode == 0, tests_err
    out = json.loads(tests_out.strip().splitlines()[-1])
    assert out == {"valve": True, "leak": False, "state": "idle", "run": "done"}
    assert any((first_tests / "numba-cache").rglob("*.nbc"))
