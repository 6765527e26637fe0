"""The rig loop's figures (issue 4) without viewers: one 10 s, 2 Hz run at 2 ms through
RigService on the simulated rig, recording to SQLite. Targets: period jitter p99 <= 200 us,
missed deadlines <= 0.1 %; the energy summary within 5 % of `ppam simulate` (ideal sensors) is
a correctness check and asserted. With 50 viewers: test_bench_load.py. docs/performance.md
("Real-time loop")."""

import tempfile

from hardware.sim_rig import SimRig
from ppam_core.config import load_config
from ppam_core.simulate import simulate
from server.control.rig_service import RigService

QUANTITIES = ("air_in_mg", "air_out_mg", "exergy_in_j", "exergy_out_j", "valve_in_ms", "valve_out_ms")


def test_bench_rig_loop_2ms(figure):
    cfg = load_config(sets=["run.duration_s=10", "energy.start_s=2"])
    ref = simulate(cfg).summary()
    with tempfile.TemporaryDirectory() as d:
        svc = RigService(SimRig(cfg), d).start()
        try:
            rec = svc.wait_run(svc.start_run(cfg), timeout=120)
            trip = svc.health()["trip"]
        finally:
            svc.shutdown()
    loop, summary = rec["loop"], rec["summary"]
    # a run the host stalled past the watchdog's 50 ms ends aborted: a figure, not a failure
    figure(f"rig loop 2 ms, no viewers: run done (1) or {trip and trip['reason']} (0)",
           float(rec["status"] == "done"), "", at_least=1)
    figure("rig loop 2 ms, no viewers: jitter p99", loop["jitter_p99_s"] * 1e6, "us", at_most=200)
    figure("rig loop 2 ms, no viewers: jitter max", loop["jitter_max_s"] * 1e6, "us")
    figure("rig loop 2 ms, no viewers: missed deadlines", 100 * loop["missed_fraction"], "%", at_most=0.1)
    figure("rig loop 2 ms, no viewers: compute p99", loop["compute_p99_s"] * 1e6, "us")
    figure(f"rig loop 2 ms, no viewers: scheduler {loop['scheduler']} (1 = FIFO)",
           float(loop["scheduler"].startswith("SCHED_FIFO")), "")
    if rec["status"] == "done":
        deviation = {q: summary["energy"]["per_period"][q]["total"] / ref["energy"]["per_period"][q]["total"] - 1
                     for q in QUANTITIES}
        worst = 100 * max(abs(v) for v in deviation.values())
        figure("rig run vs ppam simulate: largest energy deviation", worst, "%", at_most=5)
        assert worst <= 5.0  # correctness, not timing
