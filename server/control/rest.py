"""The rest between the runs of a series: the valves in the safe state (inlets closed, exhausts
open: the muscles vent and the pendulum hangs), until it is still or `rest_s` has passed, so
that every run starts from the same state. Still: the angle's swing over the last
STILL_WINDOW_S at most `settle_deg`. A rest that ends unsettled is told in the run's summary
(`series.rest`), and the run starts anyway: on a rig with little friction a swing can take
minutes to die down."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from server.control.programs import ProcedureContext, Steps

STILL_WINDOW_S = 0.5


@dataclass(frozen=True)
class Rest:
    s: float  # how long it rested
    swing_deg: float  # the angle's swing over its last window
    still: bool

    def as_dict(self) -> dict:
        return {"s": round(self.s, 3), "swing_deg": round(self.swing_deg, 4), "still": self.still}


def rest_steps(rest_s: float, settle_deg: float, period_s: float):
    """The rest's steps; their result is the Rest."""
    window = max(2, int(round(STILL_WINDOW_S / period_s)))
    ticks = max(window, int(round(rest_s / period_s)))

    def steps(ctx: ProcedureContext) -> Steps:
        angles: deque[float] = deque(maxlen=window)
        swing_deg = math.inf
        for k in range(ticks):
            m = yield ctx.io.safe_signals
            angles.append(m.theta_rad)
            if len(angles) == window:
                swing_deg = math.degrees(max(angles) - min(angles))
                if swing_deg <= settle_deg:
                    return Rest((k + 1) * period_s, swing_deg, True)
        return Rest(ticks * period_s, swing_deg, False)

    return steps
