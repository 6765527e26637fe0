"""A new student's first session: with an empty JIT cache every kernel compiles, and none of
that may happen inside a watched section (a compile there stalls the loop and trips the
watchdog). Each test runs in a fresh process with its own empty numba cache, one after the
other (two compiles side by side on a loaded 2-core host would each take twice as long)."""

import json
import os
import subprocess
import sys
import textwrap


def _env(tmp_path):
    return dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"), PPAM_DATA=str(tmp_path / "data"))


def test_first_run_with_an_empty_jit_cache_completes_without_a_trip(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli.main", "run", "--json", "--set", "run.duration_s=0.5", "--set", "energy.start_s=0.1"],
        env=_env(tmp_path), capture_output=True, text=True, timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["loop"]["ticks"] == 250
    assert any((tmp_path / "numba-cache").rglob("*.nbc"))  # it really compiled from scratch


SESSION = textwrap.dedent("""
    import json, sys
    from hardware.sim_rig import SimRig
    from ppam_core.config import load_config
    from server.control.rig_service import RigService

    cfg = load_config(sets=["run.duration_s=0.3", "energy.start_s=0.1"])
    rig = SimRig(cfg)
    svc = RigService(rig, sys.argv[1]).start()
    try:
        # generous waits: with an empty cache every kernel compiles first (minutes on a loaded host)
        out = {"valve": svc.valve_test(1, "inlet_a", timeout=600)["pass"]}
        rig.faults.leak_c_std_l_min_bar = [0.5, 0.0]
        out["leak"] = svc.leak_test(timeout=600, hold_s=0.5)["muscle1"]["pass"]
        out["state"] = svc.state
        out["run"] = svc.wait_run(svc.start_run(cfg), timeout=600)["status"]
    finally:
        svc.shutdown()
    print(json.dumps(out))
""")


def test_first_valve_test_leak_test_and_run_with_an_empty_jit_cache_do_not_trip(tmp_path):
    proc = subprocess.run([sys.executable, "-c", SESSION, str(tmp_path / "data")], env=_env(tmp_path),
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {"valve": True, "leak": False, "state": "idle", "run": "done"}
