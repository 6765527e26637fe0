"""The bring-up check of a new rig (`ppam rig-check`, the dashboard's Rig check): the first thing a
student runs after wiring a card. Three kinds of step, each on the guarded rig (RigIO: the
interlock gates every valve), each giving pass/fail checks {"name", "pass", "detail"}:

- channels: every exhaust open for VENT_S, then REST_S of readings: each pressure channel's
  volts inside its electrical range and its pressure near atmospheric, the encoder steady at
  rest, the e-stop input released. Read-only: it runs with the interlock tripped too (an open
  wire trips it), so it can say which channel is at fault.
- swing: the operator moves the pendulum by hand to +swing_deg (towards muscle 1: muscle 1's
  pressure makes the joint torque positive, eq. 2.5) and back, within SWING_RECORD_S. The
  encoder's direction and its counts per revolution follow from the peak excursion.
- valve (one per signal, after the operator's confirmation): vent, (an exhaust: fill both muscles
  through their inlets first, so the pendulum stays near the middle), pulse the signal, and check
  that the right muscle's pressure moved the right way and the other muscle's did not.

The operator-facing order and prompts are rig_check_plan.steps(); the CLI and the dashboard walk
them, asking before each step that opens a valve or needs a hand.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from hardware.channel_map import ChannelMap
from ppam_core.params import ResolvedParams
from ppam_core.signals import N_SIGNALS, SIGNAL_NAMES, signal_index
from server.control.errors import ProcedureTripped
from server.control.executor import Executor, ProgramOutcome
from server.control.programs import ProcedureContext, ProcedureProgram, Steps, run_procedure
from server.control.rig_check_plan import FILL_BAR_ABS, SWING_RECORD_S, check

VENT_S = 0.6  # every exhaust open before the rest readings
VALVE_VENT_S = 0.3  # ... and before and after each valve pulse
REST_S = 0.5
REST_BAND_BAR = 0.15  # vented: within this of atmospheric
REST_ENCODER_COUNTS = 2  # at rest the count may flicker by this much
SWING_TOLERANCE = 0.15  # counts per revolution from a hand-held mark: within 15 %
SWING_MIN_DEG = 5.0  # less than this is "no swing seen"
PULSE_S = 0.04  # one valve open this long
SETTLE_S = 0.05  # closed after a pulse before the pressures are compared
FILL_TIMEOUT_S = 1.0
MIN_MOVE_BAR = 0.1  # the pulsed muscle must move at least this much ...
CROSS_FRACTION = 0.7  # ... and the other muscle (closed; it moves with the joint) less than this fraction of it


# -- read-only stepping (runs with the interlock tripped too) ---------------------------------------
@dataclass(frozen=True)
class Readings:
    volts: np.ndarray  # (n, 2): the pressure inputs, muscle 1 and 2
    p_bar_abs: np.ndarray  # (n, 2)
    count: np.ndarray  # (n,) encoder counts
    estop: np.ndarray  # (n,) bool, the e-stop input held


def _readings(ctx: ProcedureContext, duration_s: float, out: list) -> Steps:
    """The rig read every tick with every exhaust open (the safe signals, through the interlock
    like every write); each tick's (volts, p1, p2 abs, count, e-stop input) appended to `out`."""
    for _ in range(ctx.ticks(duration_s)):
        m = yield ctx.io.safe_signals
        out.append((float(m.volts[0]), float(m.volts[1]), m.p1_abs_bar, m.p2_abs_bar, m.count, bool(m.estop)))


def _as_readings(log: list) -> Readings:
    a = np.array(log, dtype=np.float64).reshape(-1, 6)
    return Readings(a[:, 0:2], a[:, 2:4], a[:, 4], a[:, 5].astype(bool))


def _read_only(kind: str, steps, executor: Executor, rp: ResolvedParams, period_s: float, max_s: float):
    """A read-only step: runs with the interlock tripped too (it holds the rig safe throughout)."""
    program = ProcedureProgram(kind, steps, rp, period_s, max_s, executor.io, ends_on_trip=False)
    return run_procedure(executor, program)


def check_channels(executor: Executor, rp: ResolvedParams, cm: ChannelMap, atm_bar_abs: float, period_s: float,
                   on_card: bool = True) -> tuple[list[dict], ProgramOutcome]:
    """`on_card`: name the card's channels (a simulated rig has none)."""
    where = cm.qualified if on_card else (lambda name: "simulated")
    log: list = []

    def steps(ctx: ProcedureContext) -> Steps:
        yield from _readings(ctx, VENT_S, [])
        yield from _readings(ctx, REST_S, log)

    _, outcome = _read_only("rig_check", steps, executor, rp, period_s, VENT_S + REST_S + 1.0)
    rows = _as_readings(log)
    out = []
    for muscle in (1, 2):
        ch = cm.pressure_for(muscle)
        name = f"pressure {muscle} ({where(ch.channel)})"
        v = rows.volts[:, muscle - 1]
        p = rows.p_bar_abs[:, muscle - 1]
        lo, hi = float(v.min()), float(v.max())
        if lo < ch.valid_min_v or hi > ch.valid_max_v:
            bad = lo if lo < ch.valid_min_v else hi
            cause = "open wire or dead sensor" if bad < ch.valid_min_v else "short or saturated amplifier"
            out.append(check(name, False, f"reads {bad:.2f} V, outside [{ch.valid_min_v:g}, {ch.valid_max_v:g}] V: {cause}"))
            continue
        pm = float(p.mean())
        ok = abs(pm - atm_bar_abs) <= REST_BAND_BAR
        out.append(check(name, ok, f"vented: {pm:.3f} bar abs ({float(v.mean()):.3f} V); expected {atm_bar_abs:g} "
                                   f"± {REST_BAND_BAR:g} bar abs" + ("" if ok else ": offset or calibration wrong?")))
    counts = rows.count
    span = int(counts.max() - counts.min())
    out.append(check(f"encoder at rest ({where(cm.encoder.counter)})", span <= REST_ENCODER_COUNTS,
                     f"count {int(counts[-1])}, moved {span} counts in {REST_S:g} s (allowed {REST_ENCODER_COUNTS})"
                     + ("" if span <= REST_ENCODER_COUNTS else ": pendulum not at rest, or a noisy encoder line")))
    held = bool(rows.estop.any())
    line = where(cm.estop.line) if cm.estop is not None else ("not wired to the card" if on_card else "simulated")
    out.append(check(f"e-stop input ({line})", not held, "held: release it" if held else "released"))
    return out, outcome


def check_swing(executor: Executor, rp: ResolvedParams, swing_deg: float, period_s: float,
                record_s: float = SWING_RECORD_S) -> tuple[list[dict], ProgramOutcome]:
    io = executor.io
    counts_per_rev = io.rig.counts_per_rev
    # a simulated rig moves itself (its whole swing takes 4.5 moves); a real one needs the operator
    io.rig.assist_hand_swing(math.radians(swing_deg), move_s=record_s / 8.0)
    log: list = []
    _, outcome = _read_only("rig_check", lambda ctx: _readings(ctx, record_s, log), executor, rp, period_s,
                            record_s + 1.0)
    counts = _as_readings(log).count
    base = float(np.median(counts[: max(1, int(0.25 / period_s))]))
    k = int(np.argmax(np.abs(counts - base)))
    excursion = counts[k] - base
    excursion_deg = excursion * 360.0 / counts_per_rev
    if abs(excursion_deg) < SWING_MIN_DEG:
        msg = (f"the angle moved {excursion_deg:+.1f} deg (less than {SWING_MIN_DEG:g}): no swing seen; encoder not "
               "counting (wiring, counter, power)?")
        return [check("encoder direction", False, msg), check("encoder counts per revolution", False, msg)], outcome
    direction_ok = excursion > 0
    estimate = abs(excursion) * 360.0 / swing_deg
    cpr_ok = abs(estimate / counts_per_rev - 1.0) <= SWING_TOLERANCE
    return [
        check("encoder direction", direction_ok,
              f"moved towards muscle 1: {excursion_deg:+.1f} deg" + ("" if direction_ok else
              ": the angle runs backwards (swap A and B, or invert the up/down line)")),
        check("encoder counts per revolution", cpr_ok,
              f"{abs(excursion):.0f} counts for {swing_deg:g} deg: {estimate:.0f} counts/rev, configured {counts_per_rev} "
              f"(± {SWING_TOLERANCE * 100:.0f} %)" + ("" if cpr_ok else ": decoding (X1/X2/X4) or pulses per rev wrong?")),
    ], outcome


# -- the valve pulses (deadline- or card-clocked, watched by the watchdog) ------------------------------
def check_valve(executor: Executor, rp: ResolvedParams, signal: str, period_s: float,
                stop: threading.Event | None = None) -> tuple[dict, ProgramOutcome | None]:
    """One valve signal's pulse, ticked like a run."""
    io = executor.io
    idx = SIGNAL_NAMES.index(signal)
    muscle = int(signal[1])
    own, other = muscle - 1, 2 - muscle
    is_inlet = "inlet" in signal
    if io.interlock.tripped:
        rec = io.interlock.trip_record
        return check(signal, False, f"not pulsed: the interlock is tripped ({rec.reason if rec else '?'}); "
                                    "reset it first"), None

    def steps(ctx: ProcedureContext) -> Steps:
        for _ in range(ctx.ticks(VALVE_VENT_S)):
            m = yield io.safe_signals
        cmd = np.zeros(N_SIGNALS, dtype=np.int64)
        if not is_inlet:  # fill both muscles (the pendulum stays near the middle), each to FILL_BAR_ABS
            for _ in range(ctx.ticks(FILL_TIMEOUT_S)):
                p = (m.p1_abs_bar, m.p2_abs_bar)
                for k in (1, 2):
                    cmd[signal_index(k, "inlet_a")] = cmd[signal_index(k, "inlet_b")] = int(p[k - 1] < FILL_BAR_ABS)
                if not cmd.any():
                    break
                m = yield cmd
            for _ in range(ctx.ticks(SETTLE_S)):
                m = yield io.closed_signals
            filled = (m.p1_abs_bar, m.p2_abs_bar)
            if min(filled) < FILL_BAR_ABS - 0.3:
                return check(signal, False, f"the muscles did not fill through their inlets ({filled[0]:.2f}, "
                                            f"{filled[1]:.2f} bar abs): check the inlet lines and the supply first")
        m = yield io.closed_signals
        before = (m.p1_abs_bar, m.p2_abs_bar)
        cmd[:] = 0
        cmd[idx] = 1
        for _ in range(ctx.ticks(PULSE_S)):
            yield cmd
        for _ in range(ctx.ticks(SETTLE_S)):
            m = yield io.closed_signals
        after = (m.p1_abs_bar, m.p2_abs_bar)
        for _ in range(ctx.ticks(VALVE_VENT_S)):
            yield io.safe_signals
        return _judge(signal, muscle, own, other, is_inlet, before, after)

    max_s = 2 * VALVE_VENT_S + FILL_TIMEOUT_S + 2 * SETTLE_S + PULSE_S + 1.0
    program = ProcedureProgram("rig_check", steps, rp, period_s, max_s, io)
    try:
        return run_procedure(executor, program, stop)
    except ProcedureTripped as exc:
        return check(signal, False, str(exc)), getattr(exc, "outcome", None)


def _judge(signal: str, muscle: int, own: int, other: int, is_inlet: bool, before: tuple[float, float],
           after: tuple[float, float]) -> dict:
    d_own, d_other = after[own] - before[own], after[other] - before[other]
    sign = 1.0 if is_inlet else -1.0
    moved = f"muscle {muscle} {d_own:+.2f} bar, muscle {other + 1} {d_other:+.2f} bar"
    right_way = sign * d_own >= MIN_MOVE_BAR
    crossed = abs(d_other) >= CROSS_FRACTION * max(abs(d_own), MIN_MOVE_BAR)
    if right_way and not crossed:
        return check(signal, True, moved)
    if crossed and sign * d_other > 0:
        why = f"moved muscle {other + 1} instead of muscle {muscle}: valve lines swapped between the muscles?"
    elif sign * d_own <= -MIN_MOVE_BAR:
        why = f"muscle {muscle} moved the wrong way: an {'exhaust' if is_inlet else 'inlet'} valve on this line?"
    else:
        why = f"muscle {muscle} did not move: valve, its driver, the line or the supply?"
    return check(signal, False, f"{moved}: {why}")
