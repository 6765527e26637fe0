"""TEST DOUBLE for the wall clock: a clock the test moves by hand.

The real-time loop, its heartbeat and watchdog (server/control/rt_loop.LoopClock) take their
time from it (the interlock takes its time from the readings), so late ticks and stalls are
forced by the test instead of waited for, and a loaded host cannot change the outcome. Waiting for a
deadline jumps straight to it; anything else takes no time unless the test says so
(`advance_s`).
"""

from __future__ import annotations

from server.control.rt_loop import UnpacedClock


class ManualClock(UnpacedClock):
    def advance_s(self, dt_s: float) -> None:
        self.t_ns += int(round(dt_s * 1e9))
