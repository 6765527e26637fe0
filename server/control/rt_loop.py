"""The real-time loop's timing: its clocks, the heartbeat and the watchdog, and the per-tick
timing figures. The loop itself is the executor (server/control/executor.py).

- Fixed period (2 ms default, 1-10 ms allowed), deadline scheduling: sleep until SPIN_NS
  before the deadline, then spin on time.perf_counter_ns (time.sleep alone overshoots by
  50-100 us on Linux; the simulated rig, whose plant does not follow the wall clock, only
  sleeps), all of it on an injectable `LoopClock`. On a card with hardware-timed
  single point (rig.timing == "hwtsp") the card's sample clock paces the loop instead
  (SampleClock) and a missed deadline is a sample the driver reported late.
- No garbage collection inside a watched program (gc.collect() before, gc.disable() during)
  and a short GIL switch interval, so the store and telemetry threads cannot hold the loop up;
  the CPUs kept from deep idle states, so a tick does not start on a cold core
  (`realtime_section`).
- Every tick's lateness (its start minus its deadline) and compute time (read to write) are
  kept (`LoopTiming`); a missed deadline is a tick that ends after the next one should have
  started.
- A watchdog thread trips the interlock (and puts the rig in the safe state itself) when the
  loop stops beating.
"""

from __future__ import annotations

import gc
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from hardware.interlock import Interlock
from hardware.rig import Rig
from server.control.rt_priority import cpu_latency_held, elevated_priority

MIN_PERIOD_S, MAX_PERIOD_S = 0.001, 0.010
SPIN_NS = 250_000  # spin the last 250 us before each deadline
# watchdog_timeout_s on a simulated plant: a hung loop, not the scheduling stalls of a loaded host
# (more than 250 ms were seen in the test suite at load 7 on 2 cores)
SIM_WATCHDOG_S = 1.0
CHUNK_S = 0.09  # rows handed to storage every 90 ms of data: with the commit time, a crash loses <= 100 ms
TELEMETRY_HZ = 50.0
JITTER_BINS_US = (0, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10_000, math.inf)
SWITCH_INTERVAL_S = 1e-4


def check_period(period_s: float) -> None:
    if not MIN_PERIOD_S - 1e-12 <= period_s <= MAX_PERIOD_S + 1e-12:
        raise ValueError(f"loop period {period_s:g} s outside [{MIN_PERIOD_S:g}, {MAX_PERIOD_S:g}] s")


class LoopClock:
    """The loop's time: time.perf_counter_ns, and a deadline reached by sleeping until spin_ns
    before it, then spinning (time.sleep alone overshoots by 50-100 us on Linux), or by sleeping
    alone when the wait does not ask to spin (the simulated rig: see tick_clock). The deadline
    clock, the heartbeat and the watchdog share one; tests hand them a clock they advance
    themselves (tests/clocks.py), so late ticks and stalls are forced, not waited for."""

    def __init__(self, spin_ns: int = SPIN_NS):
        self.spin_ns = spin_ns

    def now_ns(self) -> int:
        return time.perf_counter_ns()

    def wait_until_ns(self, deadline_ns: int, spin: bool = True) -> int:
        """Block until deadline_ns; returns the time of the wake-up (>= deadline_ns). Without
        `spin` it sleeps the whole way and wakes by the sleep's overshoot late."""
        remaining = deadline_ns - time.perf_counter_ns()
        margin_ns = self.spin_ns if spin else 0
        if remaining > margin_ns:
            time.sleep((remaining - margin_ns) * 1e-9)
        now = time.perf_counter_ns()
        while now < deadline_ns:
            now = time.perf_counter_ns()
        return now


WALL_CLOCK = LoopClock()


class UnpacedClock(LoopClock):
    """A deadline is reached at once, nothing else moves the time: for a simulated plant, whose time
    is its ticks, run as fast as the loop computes (studies); tests move it by hand (tests/clocks.py)."""

    def __init__(self, start_ns: int = 1_000_000_000) -> None:
        super().__init__()
        self.t_ns = start_ns

    def now_ns(self) -> int:
        return self.t_ns

    def wait_until_ns(self, deadline_ns: int, spin: bool = True) -> int:
        self.t_ns = max(self.t_ns, deadline_ns)
        return self.t_ns


class DeadlineClock:
    """Ticks every period_ns from start(); `spin`: reach each deadline by spinning its last
    spin_ns (see tick_clock)."""

    def __init__(self, period_s: float, clock: LoopClock = WALL_CLOCK, spin: bool = True):
        self.period_ns = int(round(period_s * 1e9))
        self.clock = clock
        self.spin = spin
        self.deadline_ns = 0

    def start(self) -> None:
        self.deadline_ns = self.clock.now_ns() + self.period_ns

    def wait(self) -> int:
        """Block until the current deadline; returns the lateness (ns) of the wake-up."""
        return self.clock.wait_until_ns(self.deadline_ns, self.spin) - self.deadline_ns

    def advance(self, now_ns: int) -> None:
        """Next deadline; more than a period behind (an overrun) the schedule restarts from now
        instead of firing a burst of late ticks."""
        self.deadline_ns += self.period_ns
        if now_ns > self.deadline_ns + self.period_ns:
            self.deadline_ns = now_ns + self.period_ns

    def missed(self, end_ns: int) -> bool:
        """The tick that ended at end_ns ran past the start of the next one."""
        return end_ns > self.deadline_ns + self.period_ns

    def missed_after_last(self) -> bool:
        """A lateness of the last tick found only after it (the card's late write)."""
        return False

    def stop(self) -> None:
        pass


class SampleClock:
    """The card's sample clock paces the loop (hardware-timed single point): wait() blocks in the
    driver until the next sample is in. Lateness is how much a wake-up interval exceeded the
    period (the clock edge itself is not visible to software); a tick is missed when the driver
    reports its wait or a read late, or a read or write of the previous tick came late; the
    last tick's, which no wait follows, is asked after it (`missed_after_last`)."""

    timing = "hwtsp"

    def __init__(self, rig: Rig, period_s: float):
        self.rig, self.period_s = rig, period_s
        self.period_ns = int(round(period_s * 1e9))
        self.deadline_ns = 0
        self._late = False
        self._prev_ns = 0

    def start(self) -> None:
        self.rig.start_sample_clock(self.period_s)
        self._prev_ns = 0

    def wait(self) -> int:
        self._late = self.rig.wait_for_sample()
        now = time.perf_counter_ns()
        lateness = max(0, now - self._prev_ns - self.period_ns) if self._prev_ns else 0
        self._prev_ns = self.deadline_ns = now
        return lateness

    def advance(self, now_ns: int) -> None:
        pass

    def missed(self, end_ns: int) -> bool:
        return self._late

    def missed_after_last(self) -> bool:
        return self.rig.late_since_wait()

    def stop(self) -> None:
        self.rig.stop_sample_clock()


def tick_clock(rig: Rig, period_s: float, clock: LoopClock = WALL_CLOCK) -> DeadlineClock | SampleClock:
    """What paces the loop on this rig: its card's sample clock (hwtsp) or the deadline clock.
    The deadline clock spins only where the plant follows the wall clock (a card): a simulated
    plant advances one period per tick, so a tick woken by the sleep's overshoot late changes
    nothing there, and the spin cost every running loop ~15 % of a core (measured) at SCHED_FIFO
    priority, taken from the web process and the browsers on the same machine."""
    if rig.timing == "hwtsp":
        return SampleClock(rig, period_s)
    return DeadlineClock(period_s, clock, spin=rig.plant_follows_wall_clock)


@dataclass
class LoopTiming:
    period_s: float
    lateness_ns: np.ndarray
    compute_ns: np.ndarray
    missed: np.ndarray  # bool per tick
    ticks: int = 0
    scheduler: str = "SCHED_OTHER"
    cpu_latency_us: int | None = None  # the CPU wake-up latency held while it ran (None: none)
    timing: str = "software"  # what paced the loop: "hwtsp" (the card's sample clock) or "software"
    # calls from Python into compiled kernels (program, interlock, simulated plant) and into the
    # card's driver over the ticks, counted by the executor (None: the rig has no driver)
    kernel_calls: int = 0
    driver_calls: int | None = None

    @classmethod
    def allocate(cls, period_s: float, capacity: int) -> LoopTiming:
        return cls(period_s, np.zeros(capacity, np.int64), np.zeros(capacity, np.int64), np.zeros(capacity, bool))

    def summary(self) -> dict:
        n = self.ticks
        late = self.lateness_ns[:n] * 1e-9
        comp = self.compute_ns[:n] * 1e-9
        counts, _ = np.histogram(late * 1e6, bins=np.array(JITTER_BINS_US, dtype=float))
        missed = int(self.missed[:n].sum())

        def q(a: np.ndarray, p: float) -> float:
            return float(np.percentile(a, p)) if a.size else 0.0

        return {
            "period_s": self.period_s, "ticks": n, "missed": missed, "scheduler": self.scheduler,
            "cpu_latency_us": self.cpu_latency_us, "timing": self.timing,
            "missed_fraction": missed / n if n else 0.0,
            "jitter_p50_s": q(late, 50), "jitter_p99_s": q(late, 99),
            "jitter_max_s": float(late.max()) if n else 0.0,
            "compute_p50_s": q(comp, 50), "compute_p99_s": q(comp, 99),
            "compute_max_s": float(comp.max()) if n else 0.0,
            "kernel_calls_per_tick": self.kernel_calls / n if n else 0.0,
            **({} if self.driver_calls is None else {"driver_calls_per_tick": self.driver_calls / n if n else 0.0}),
            "jitter_histogram": {"edges_us": [b if math.isfinite(b) else None for b in JITTER_BINS_US],
                                 "counts": counts.astype(int).tolist()},
        }


@dataclass(frozen=True)
class RealtimeGrant:
    """What a realtime section obtained from the OS."""

    scheduler: str = "SCHED_OTHER"  # "SCHED_FIFO <prio>" or "SCHED_OTHER"
    cpu_latency_us: int | None = None  # cpu_latency_held()'s


@contextmanager
def realtime_section() -> Iterator[RealtimeGrant]:
    """gc collected then disabled, short GIL switch interval, the calling thread at
    elevated_priority() and the CPUs' wake-up latency held (cpu_latency_held): on a shared
    machine this is what keeps the p99 wake-up lateness in microseconds rather than hundreds of
    them. Everything is restored afterwards."""
    gc_was = gc.isenabled()
    switch = sys.getswitchinterval()
    gc.collect()
    gc.disable()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        with elevated_priority() as policy, cpu_latency_held() as latency_us:
            yield RealtimeGrant(policy, latency_us)
    finally:
        sys.setswitchinterval(switch)
        if gc_was:
            gc.enable()


def watchdog_timeout_s(rig: Rig, period_s: float) -> float:
    """How long an armed loop may go without a beat before the watchdog trips it. Driving a real
    plant: 20 periods, at least 50 ms (meanwhile the valves stay where they were). On a
    simulated plant, which waits for the loop, a stall harms nothing and only a hung loop
    matters: a loaded host's scheduling stalls (tens of ms, at times more) must not end runs."""
    return max(0.05, 20 * period_s) if rig.plant_follows_wall_clock else SIM_WATCHDOG_S


class Heartbeat:
    """The loop's last beat on `clock`, read by the watchdog (a plain int store is atomic under
    the GIL). The loop keeps time on its heartbeat's clock, so one clock drives both."""

    def __init__(self, clock: LoopClock = WALL_CLOCK) -> None:
        self.clock = clock
        self.ns = clock.now_ns()
        self.armed_timeout_ns = 0  # 0 = not watched
        self.tick = 0  # ticks completed in the current run (run time = tick x period)
        self.wake = threading.Event()  # set while armed: a disarmed watchdog sleeps on it

    def beat(self) -> None:
        self.ns = self.clock.now_ns()

    def arm(self, timeout_s: float) -> None:
        self.ns = self.clock.now_ns()
        self.tick = 0
        self.armed_timeout_ns = int(timeout_s * 1e9)
        self.wake.set()

    def disarm(self) -> None:
        self.armed_timeout_ns = 0
        self.wake.clear()


class Watchdog(threading.Thread):
    """Trips the interlock and puts the rig in the safe state if the armed loop stops beating,
    on any rig: a stalled loop leaves the valves where they were."""

    def __init__(self, heartbeat: Heartbeat, interlock: Interlock, rig: Rig,
                 on_trip: Callable[[float], None] | None = None, check_s: float = 0.005):
        super().__init__(name="ppam-watchdog", daemon=True)
        self.heartbeat, self.interlock, self.rig = heartbeat, interlock, rig
        self.on_trip = on_trip
        self.check_s = check_s
        self._stop_event = threading.Event()

    def run(self) -> None:
        # Disarmed (the service idle) it sleeps until armed: looking every check_s at nothing
        # cost an idle rig process 1.6 % of a core, half its idle CPU.
        hb = self.heartbeat
        while not self._stop_event.is_set():
            if not hb.armed_timeout_ns:
                hb.wake.wait()
            elif not self._stop_event.wait(self.check_s):
                self.check()

    def check(self) -> bool:
        """One look at the heartbeat (every check_s in the thread); True if it tripped now."""
        hb = self.heartbeat
        timeout = hb.armed_timeout_ns
        if not timeout:
            return False
        stalled = hb.clock.now_ns() - hb.ns
        if stalled <= timeout:
            return False
        latched = self.interlock.trip("watchdog", stalled_ms=stalled * 1e-6)
        if latched:
            try:
                self.rig.go_safe()
            finally:
                if self.on_trip:
                    self.on_trip(stalled * 1e-9)
        hb.disarm()
        return latched

    def stop(self) -> None:
        self._stop_event.set()
        self.heartbeat.wake.set()


def chunk_ticks(period_s: float) -> int:
    return max(1, int(math.floor(CHUNK_S / period_s + 1e-9)))
