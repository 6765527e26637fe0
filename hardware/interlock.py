"""Software interlocks around every rig (SPEC §11; thesis §2.3.5's safety board in software).

- desired pressure clamped to 4 bar abs (the controller's `pressure_max_bar`): a run whose clamp
  lies within 0.5 bar of the trip is refused before it starts (offline studies may go higher);
- trip on a measured 4.5 bar abs, the e-stop (input or operator), a pressure sensor out of its
  electrical range (open wire, short), an encoder jump or an angle outside the joint's range,
  repeated loop overruns (on the card only: see `InterlockLimits.overrun_trip`), a stalled loop
  (watchdog) or a lost parent process;
- an encoder jump is a count step between two checks larger than the joint can move at
  `max_joint_speed_rad_s` in the time between them: the longer of the tick period the owner
  declares (`set_tick_period`: the run's sample time, the idle monitor's period) and the time
  between the two readings on the rig's own clock (`RigReading.timestamp_s`: the card's read
  time; on the simulated rig its plant time, which moves one configured period per write
  whatever the wall clock does), plus two counts of quantisation slack. So a 2 ms run and the
  idle monitor after it are judged by the same physical speed, never by a fixed count;
- a trip closes the inlets, opens every exhaust, closes supply, opens vent, and latches until
  reset (refused while the cause is still present);
- no muscle ever has an inlet and an exhaust open together: enforced on every write.

The interlock reads no clock of its own: time comes with the readings, so tests set it instead of
racing the wall clock.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ppam_core.config import ConfigError
from ppam_core.gating import exclusive_signals, gate_signals
from ppam_core.signals import SAFE_SIGNALS

TRIP_PRESSURE_BAR_ABS = 4.5
# The controller's clamp keeps this far under the trip, so that a pressure overshoot of the
# bang-bang loop (a valve delay's worth of filling) cannot reach it.
TRIP_MARGIN_BAR = 0.5
CLAMP_PRESSURE_BAR_ABS = TRIP_PRESSURE_BAR_ABS - TRIP_MARGIN_BAR
DEFAULT_TICK_PERIOD_S = 0.002
OVERRUN_WINDOW_TICKS = 250


class InterlockTripped(RuntimeError):
    """An action refused because the interlock is latched (reset first)."""


def check_pressure_clamp(pressure_max_bar: float, atm_bar_abs: float,
                         trip_bar_abs: float = TRIP_PRESSURE_BAR_ABS) -> None:
    """Refuse (ConfigError naming the key) a desired-pressure clamp closer than TRIP_MARGIN_BAR
    to the rig's trip; offline studies are not bound by it (config range up to 3.5 bar)."""
    highest_bar = trip_bar_abs - TRIP_MARGIN_BAR - atm_bar_abs
    if pressure_max_bar > highest_bar + 1e-9:
        raise ConfigError([
            f"controller.pressure_max_bar = {pressure_max_bar:g}: on the rig at most {highest_bar:g} bar gauge "
            f"({trip_bar_abs - TRIP_MARGIN_BAR:g} bar abs, {TRIP_MARGIN_BAR:g} bar under the "
            f"{trip_bar_abs:g} bar abs trip); higher values are for offline studies only"
        ])


def enforce_exclusive(signals: np.ndarray) -> int:
    """Close the inlets of any muscle whose inlet and exhaust are both commanded open (the safe
    side wins); returns how many muscles needed it (0 for a correct controller)."""
    return int(exclusive_signals(signals))


@dataclass(frozen=True)
class InterlockLimits:
    trip_pressure_bar_abs: float = TRIP_PRESSURE_BAR_ABS
    valid_volts: tuple[tuple[float, float], tuple[float, float]] = ((0.4, 9.5), (0.4, 9.5))
    angle_limit_rad: float = math.radians(40.0)  # the joint's mechanical range (contraction 5-35 % ~ +-35 deg)
    # fastest plausible joint speed: ~3x the fastest trajectory allowed (20 deg at 4 Hz: 8.8 rad/s)
    max_joint_speed_rad_s: float = 25.0
    encoder_counts_per_rev: int = 4096
    encoder_slack_counts: int = 2  # quantisation of the two counts compared
    # On the card, sustained overruns (10 misses = 4 % of 0.5 s at 2 ms; `loop.overrun_trip`)
    # trip the loop: the real joint moves on while the controller is late. A lone burst of late
    # wake-ups from the host does not: a stall is the watchdog's job, and overpressure has its
    # own trip. None = count missed deadlines only (the simulated rig: its plant advances one
    # nominal period per tick whatever the wall clock does, so a late tick endangers nothing).
    overrun_trip: int | None = 10  # this many missed deadlines ...
    overrun_window_ticks: int = OVERRUN_WINDOW_TICKS  # ... within this many ticks trip the loop


@dataclass
class TripRecord:
    reason: str
    detail: dict = field(default_factory=dict)
    wall_time_s: float = 0.0


class Interlock:
    """Latched software interlock. check() runs on every tick in the loop thread; trip() may be
    called from any thread (watchdog, command handler)."""

    def __init__(self, limits: InterlockLimits | None = None):
        self.limits = limits or InterlockLimits()
        self._lock = threading.Lock()
        self._trip: TripRecord | None = None
        self.trip_count = 0  # bumps on every new latch; the loop logs one event per bump
        self.kernel_calls = 0  # gate()'s compiled calls so far (the executor's loop figures)
        self._misses: deque[int] = deque()  # ticks of the latest missed deadlines (overrun_trip of them)
        self._last_count: int | None = None
        self._last_count_t_s = 0.0  # the reading's timestamp at the check that read _last_count
        self._tick_period_s = DEFAULT_TICK_PERIOD_S
        self._estop_input = False
        self._last_p_max_bar_abs = 0.0
        self._last_volts_bad = False
        # called (outside the lock, on the tripping thread) with each new latch: the owner keeps
        # it durably (server/control/latch.py); it must not block the loop
        self.on_latch: Callable[[TripRecord], None] | None = None

    # -- state ---------------------------------------------------------------------------
    @property
    def tripped(self) -> bool:
        return self._trip is not None

    @property
    def trip_record(self) -> TripRecord | None:
        return self._trip

    def trip(self, reason: str, **detail) -> bool:
        """Latch the safe state; True if this call latched it (the first cause is kept)."""
        with self._lock:
            if self._trip is not None:
                return False
            self._trip = rec = TripRecord(reason, detail, time.time())
            self.trip_count += 1
        if self.on_latch is not None:
            self.on_latch(rec)
        return True

    def reset(self) -> None:
        """Unlatch; refused while the e-stop input is held or a measured cause persists."""
        with self._lock:
            if self._estop_input:
                raise InterlockTripped("reset refused: the e-stop input is still active")
            if self._last_p_max_bar_abs >= self.limits.trip_pressure_bar_abs:
                raise InterlockTripped(
                    f"reset refused: a muscle still reads {self._last_p_max_bar_abs:.2f} bar abs "
                    f">= {self.limits.trip_pressure_bar_abs} bar abs")
            if self._last_volts_bad:
                raise InterlockTripped("reset refused: a pressure sensor is still out of its electrical range")
            self._trip = None
            self.clear_overruns()
            self._last_count = None

    def rebase_encoder(self) -> None:
        """Forget the previous count (after an index re-zero or between runs)."""
        self._last_count = None

    def set_tick_period(self, period_s: float) -> None:
        """The period at which check() will now be called (run sample time, idle monitor)."""
        self._tick_period_s = float(period_s)

    def encoder_step_limit_counts(self, dt_s: float) -> float:
        """The largest count step the joint can make in dt_s at max_joint_speed_rad_s."""
        lim = self.limits
        return lim.max_joint_speed_rad_s * dt_s * lim.encoder_counts_per_rev / (2.0 * math.pi) \
            + lim.encoder_slack_counts

    # -- per-tick checks -----------------------------------------------------------------
    def check(self, p1_abs_bar: float, p2_abs_bar: float, volts: np.ndarray, estop_input: bool,
              encoder_count: int, theta_rad: float, t_s: float) -> bool:
        """Check one tick's measurements, read at `t_s` on the rig's clock; returns True when the
        interlock is (now) tripped."""
        lim = self.limits
        self._estop_input = estop_input
        v1, v2 = volts.item(0), volts.item(1)  # Python floats: less code per tick than numpy scalars
        (lo1, hi1), (lo2, hi2) = lim.valid_volts
        bad = not (lo1 <= v1 <= hi1) or not (lo2 <= v2 <= hi2)
        self._last_volts_bad = bad
        p_max = max(p1_abs_bar, p2_abs_bar)
        self._last_p_max_bar_abs = p_max if not bad else 0.0
        if self._last_count is None:
            step, dt_s = 0, self._tick_period_s
        else:
            step = abs(encoder_count - self._last_count)
            dt_s = max(self._tick_period_s, t_s - self._last_count_t_s)
        self._last_count = encoder_count
        self._last_count_t_s = t_s
        if self._trip is not None:
            return True
        if estop_input:
            self.trip("estop_input")
        elif bad:
            self.trip("sensor_range", volts=[v1, v2], valid_volts=[list(lim.valid_volts[0]), list(lim.valid_volts[1])])
        elif p_max >= lim.trip_pressure_bar_abs:
            self.trip("overpressure", p1_bar_abs=p1_abs_bar, p2_bar_abs=p2_abs_bar,
                      limit_bar_abs=lim.trip_pressure_bar_abs)
        elif step and step > self.encoder_step_limit_counts(dt_s):
            self.trip("encoder_jump", step_counts=int(step), limit_counts=self.encoder_step_limit_counts(dt_s),
                      dt_s=dt_s, max_joint_speed_rad_s=lim.max_joint_speed_rad_s)
        elif abs(theta_rad) > lim.angle_limit_rad:
            self.trip("angle_range", theta_deg=math.degrees(theta_rad),
                      limit_deg=math.degrees(lim.angle_limit_rad))
        return self._trip is not None

    def clear_overruns(self) -> None:
        """Forget the missed deadlines counted so far: a run counts its own ticks from 0, so the
        misses of an earlier run (other tick numbers) must not add to its window."""
        self._misses.clear()

    def note_overrun(self, tick: int) -> bool:
        """A missed deadline at `tick` (the loop counts and reports every one); with `overrun_trip`
        set, trip once that many fall within `overrun_window_ticks`. True when (now) tripped."""
        lim = self.limits
        if lim.overrun_trip is None:
            return self._trip is not None
        if self._misses.maxlen != lim.overrun_trip:  # the policy changed (a new run's configuration)
            self._misses = deque(self._misses, maxlen=lim.overrun_trip)
        self._misses.append(tick)
        if len(self._misses) == lim.overrun_trip and tick - self._misses[0] < lim.overrun_window_ticks:
            self.trip("overrun", misses=lim.overrun_trip, window_ticks=lim.overrun_window_ticks)
        return self._trip is not None

    # -- outputs -------------------------------------------------------------------------
    def gate(self, commanded: np.ndarray, out: np.ndarray) -> tuple[bool, bool]:
        """Fill `out` with what may be written for `commanded`; returns (supply, vent)."""
        if self._trip is not None:
            out[:] = SAFE_SIGNALS
            return False, True
        gate_signals(commanded, out)
        self.kernel_calls += 1
        return True, False

    def gated(self, signals: np.ndarray, safe: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """What may be written for `signals` that already passed `close_conflicting_inlets` (the
        compiled tick applies it inline, ppam_core/gating.py): `safe` once tripped, else
        `signals` as they are; returns (the signals to write, supply, vent)."""
        if self._trip is not None:
            return safe, False, True
        return signals, True, False
