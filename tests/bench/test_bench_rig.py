"""The rig loop's figures without viewers: one 10 s, 2 Hz run at 2 ms through
RigService on the simulated rig, recording to SQLite. Targets: period jitter p99 <= 200 us,
missed deadlines <= 0.1 %; the energy summary within 5 % of `ppam simulate` (ideal sensors) is
a correctness check and asserted. Twice: as the simulated rig runs (its deadline clock sleeps
all the way) and with the card's timing policy on the simulated plant (the last 250 us before
each deadline spun, overruns and the 50 ms watchdog tripping), the loop's real-time figure.
The compiled tick's figures: compute per tick (read to write, the plant included) p50 <= 25 us
and p99 <= 60 us on the simulated rig, at most 2 calls from Python into kernels per tick
(allocations per tick: test_bench_tick.py). With 50 viewers: test_bench_load.py.
docs/performance.md ("Real-time loop")."""

import statistics
import tempfile
import time

import pytest

from hardware.calibration import nominal_calibration
from hardware.channel_map import load_channel_map
from hardware.rig_io import RigIO
from hardware.sim_rig import SimRig
from ppam_core.config import load_config
from ppam_core.controller import Controller
from ppam_core.params import resolve
from ppam_core.simulate import simulate
from server.control.programs import run_experiment
from server.control.rig_service import RigService, rig_interlock
from server.control.rt_loop import Heartbeat, LoopClock
from server.control.rt_priority import cpu_latency_held

QUANTITIES = ("air_in_mg", "air_out_mg", "exergy_in_j", "exergy_out_j", "valve_in_ms", "valve_out_ms")


class CardTimedSimRig(SimRig):
    """The simulated plant under the card's timing policy (no NI card exists here)."""

    plant_follows_wall_clock = True


@pytest.mark.parametrize(("rig_class", "how"), [(SimRig, "simulated rig"), (CardTimedSimRig, "card timing")],
                         ids=["simulated rig", "card timing"])
def test_bench_rig_loop_2ms(figure, rig_class, how):
    cfg = load_config(sets=["run.duration_s=10", "energy.start_s=2"])
    ref = simulate(cfg).summary()
    with tempfile.TemporaryDirectory() as d:
        svc = RigService(rig_class(cfg), d).start()
        try:
            rec = svc.wait_run(svc.start_run(cfg), timeout=120)
            trip = svc.health()["trip"]
        finally:
            svc.shutdown()
    loop, summary = rec["loop"], rec["summary"]
    # a run the host stalled past the watchdog's 50 ms ends aborted: a figure, not a failure
    figure(f"rig loop 2 ms, no viewers, {how}: run done (1) or {trip and trip['reason']} (0)",
           float(rec["status"] == "done"), "", at_least=1)
    figure(f"rig loop 2 ms, no viewers, {how}: jitter p99", loop["jitter_p99_s"] * 1e6, "us", at_most=200)
    figure(f"rig loop 2 ms, no viewers, {how}: jitter max", loop["jitter_max_s"] * 1e6, "us")
    figure(f"rig loop 2 ms, no viewers, {how}: missed deadlines", 100 * loop["missed_fraction"], "%", at_most=0.1)
    sim = rig_class is SimRig  # the compiled tick's targets are the simulated rig's
    figure(f"rig loop 2 ms, no viewers, {how}: compute p50", loop["compute_p50_s"] * 1e6, "us",
           at_most=25 if sim else None)
    figure(f"rig loop 2 ms, no viewers, {how}: compute p99", loop["compute_p99_s"] * 1e6, "us",
           at_most=60 if sim else None)
    figure(f"rig loop 2 ms, no viewers, {how}: calls into kernels per tick", loop["kernel_calls_per_tick"], "",
           at_most=2)
    figure(f"rig loop 2 ms, no viewers, {how}: scheduler {loop['scheduler']} (1 = FIFO)",
           float(loop["scheduler"].startswith("SCHED_FIFO")), "")
    figure(f"rig loop 2 ms, no viewers, {how}: CPU wake-up latency held {loop['cpu_latency_us']} us (1 = held)",
           float(loop["cpu_latency_us"] is not None), "")
    if rec["status"] == "done":
        deviation = {q: summary["energy"]["per_period"][q]["total"] / ref["energy"]["per_period"][q]["total"] - 1
                     for q in QUANTITIES}
        worst = 100 * max(abs(v) for v in deviation.values())
        figure(f"rig run vs ppam simulate, {how}: largest energy deviation", worst, "%", at_most=5)
        assert worst <= 5.0  # correctness, not timing


class BackToBack(LoopClock):
    """Real time, and every deadline already reached: ticks run back to back, so the code and data
    of a tick are still in the caches when the next starts."""

    def wait_until_ns(self, deadline_ns: int, spin: bool = True) -> int:
        return self.now_ns()


def test_bench_compiled_tick_back_to_back(figure):
    """The compiled tick's own cost (read to write, the plant's 40 RK4 steps included) with warm
    caches: what the loop above adds to it is the host's wake-up from each 2 ms sleep."""
    cfg = load_config(sets=["run.duration_s=10"])
    rp = resolve(cfg)
    rig = SimRig(cfg)
    io = RigIO(rig, rig_interlock(rig, cfg), nominal_calibration(load_channel_map()))
    outcome = run_experiment(io, Controller(rp.controller), rp, 5000, on_chunk=lambda *chunk: None,
                             heartbeat=Heartbeat(BackToBack()))
    loop = outcome.loop
    assert outcome.end == "completed"
    figure("compiled tick back to back (warm caches), simulated rig: compute p50", loop["compute_p50_s"] * 1e6, "us")
    figure("compiled tick back to back (warm caches), simulated rig: compute p99", loop["compute_p99_s"] * 1e6, "us")


def _reference_work(values: list[float]) -> float:
    """A fixed piece of pure Python, none of the tick's code: ~15 us with warm caches."""
    return sum(v * v for v in values)


def test_bench_host_wake_up_penalty(figure):
    """The host's own share of the loop's compute figure: a fixed workload that shares no code with
    the tick, timed right after a 1.75 ms sleep (as the loop's tick runs) and back to back, then
    after the same sleep with the CPU wake-up latency the loop holds (cpu_latency_held). Their
    ratio is what any code pays on this host for waking from the loop's sleep."""
    values = [float(i) for i in range(300)]

    def p50_us(pause_s: float) -> float:
        samples = []
        for _ in range(2000):
            if pause_s:
                time.sleep(pause_s)
            t0 = time.perf_counter_ns()
            _reference_work(values)
            samples.append(time.perf_counter_ns() - t0)
        return statistics.median(samples) * 1e-3

    slept, warm = p50_us(0.00175), p50_us(0.0)
    with cpu_latency_held() as held:
        slept_held = p50_us(0.00175)
    figure("reference workload (no tick code) after a 1.75 ms sleep: p50", slept, "us")
    figure("reference workload back to back: p50", warm, "us")
    figure("host wake-up penalty (after sleep / back to back, p50)", slept / warm, "x")
    if held is not None:
        figure(f"host wake-up penalty, CPU wake-up latency held at {held} us", slept_held / warm, "x")
