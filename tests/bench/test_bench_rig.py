"""The rig loop's figures (issue 4): on the simulated rig at 2 ms, period jitter p99 <= 200 us,
missed deadlines <= 0.1 %, energy summary within 5 % of `ppam simulate` (ideal sensors).
Run with `make bench`; the numbers go to docs/performance.md (section "Real-time loop")."""

import json
import tempfile

from hardware.sim_rig import SimRig
from ppam_core.config import load_config
from ppam_core.simulate import simulate
from server.control.rig_service import RigService

QUANTITIES = ("air_in_mg", "air_out_mg", "exergy_in_j", "exergy_out_j", "valve_in_ms", "valve_out_ms")


def test_bench_rig_loop_2ms(benchmark):
    cfg = load_config(sets=["run.duration_s=10", "energy.start_s=2"])
    ref = simulate(cfg).summary()
    with tempfile.TemporaryDirectory() as d:
        svc = RigService(SimRig(cfg), d).start()
        try:
            def once():
                return svc.wait_run(svc.start_run(cfg), timeout=60)
            rec = benchmark.pedantic(once, rounds=1, iterations=1)
        finally:
            svc.shutdown()
    loop, summary = rec["loop"], rec["summary"]
    deviation = {q: summary["energy"]["per_period"][q]["total"] / ref["energy"]["per_period"][q]["total"] - 1
                 for q in QUANTITIES}
    figures = {"jitter_p99_us": loop["jitter_p99_s"] * 1e6, "jitter_max_us": loop["jitter_max_s"] * 1e6,
               "missed": loop["missed"], "ticks": loop["ticks"], "missed_pct": 100 * loop["missed_fraction"],
               "compute_p99_us": loop["compute_p99_s"] * 1e6,
               "max_energy_deviation_pct": 100 * max(abs(v) for v in deviation.values())}
    benchmark.extra_info.update(figures)
    print(json.dumps(figures))
    assert max(abs(v) for v in deviation.values()) <= 0.05
    if not benchmark.disabled:
        # Timing targets are judged by `make bench` only: under `make test` other suites share
        # the two cores, and a timing figure there says nothing about the loop.
        assert loop["jitter_p99_s"] <= 200e-6
        assert loop["missed_fraction"] <= 0.001
