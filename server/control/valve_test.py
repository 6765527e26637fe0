"""The Valves Test of the thesis's GUI, made quantitative, and a leak test.

Valve test: both muscles are brought to a start pressure (low for an inlet, high for an
exhaust), then one signal of one muscle is pulsed (default 5 x 20 ms on, 80 ms off). During
each pulse the measured pressure slope (a least-squares line through the samples taken while
the valve is fully open) is compared with the ISO 6358 model's expectation at the measured
pressure and volume (eq 3.17, volume change from the measured angle): pass when the mean
measured slope is within `tolerance` of the mean expected one. Every tick of the test, the preset
included, is also returned as `record` (rows of the run layout): the rig service stores it as a
run that `ppam identify` replays, and the valve's conductance is fitted from it
(ppam_core/identification/valve.py).

Leak test: both muscles filled (one alone would swing the pendulum to its stop), every valve
closed; the decay of P (V/V0)^n (constant for a tight closed muscle however the pendulum swings)
is the leak, in bar/s at the start volume. `pressure_slope_bar_s` and `pass` judge the plan's
muscle (both when it names none: the steeper slope, pass only if both pass).

Both are refused while a run is active (by the caller) and when the plan would take a muscle
past the 4 bar abs clamp; they stop at the clamp if the model was optimistic. Both run on the
executor (server/control/programs.py): their steps are generators of signals, every tick paced,
watched and recorded like a run's, and both return their `loop` figures and `outcome` (the
ticks as rows of the run layout, which the rig service stores as a run of their kind). Their
steps log into arrays allocated before the first tick and call the bang-bang's and the signal
layout's Python originals (no compiled call of their own: the interlock's gate and the rig's
write are a tick's only ones).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from hardware.interlock import CLAMP_PRESSURE_BAR_ABS
from ppam_core.bangbang import BangBangLevels, bangbang_update
from ppam_core.gating import exclusive_signals, gate_signals
from ppam_core.params import ResolvedParams
from ppam_core.signals import N_SIGNALS, open_valve_counts, signal_index, write_valve_counts
from ppam_core.valve_model import closed_muscle_invariant_pa, expected_pressure_slope_pa_s, muscle_volume_m3, pressure_after_s
from server.control.errors import ProcedureRefused, ProcedureTripped, reset_first
from server.control.executor import Executor
from server.control.plans import LeakTestPlan, ValveTestPlan
from server.control.programs import ProcedureContext, ProcedureProgram, Steps, run_procedure

PRESET_TIMEOUT_S = 4.0


def load_kernels() -> None:
    """Load every compiled kernel a procedure's tick calls (the interlock's gate, the
    exclusivity rule) before the watched ticks."""
    signals = np.zeros(N_SIGNALS, dtype=np.int64)
    gate_signals(signals, signals.copy())
    exclusive_signals(signals)


# the kernels' Python originals: a tick's few comparisons, without a call into numba each
bangbang_step = bangbang_update.py_func
set_valve_counts = write_valve_counts.py_func


def _preset_levels(band_bar: float) -> BangBangLevels:
    lv = (-0.15, -band_bar, -band_bar, band_bar, band_bar, 0.15)
    return BangBangLevels(lv, lv, math.inf)


def preset(ctx: ProcedureContext, targets_bar_abs: tuple[float, float], band_bar: float = 0.03,
           timeout_s: float = PRESET_TIMEOUT_S) -> Steps:
    """Bring both muscles to the target absolute pressures with the bang-bang of Figure 3.2,
    its levels set to the band (one valve group within 0.15 bar, both beyond)."""
    levels = _preset_levels(band_bar)
    sig = np.zeros(N_SIGNALS, dtype=np.int64)
    counts = [(0, 0), (0, 0)]
    settled = 0
    m = ctx.m
    for _ in range(int(timeout_s / ctx.period_s)):
        ok = True
        for k, p in enumerate((m.p1_abs_bar, m.p2_abs_bar)):
            err = targets_bar_abs[k] - p
            counts[k] = bangbang_step(err, p, counts[k][0], counts[k][1], levels)
            set_valve_counts(sig, k + 1, counts[k][0], counts[k][1])
            if abs(err) > band_bar:
                ok = False
        settled = settled + 1 if ok else 0
        if settled >= 10:
            return
        m = yield sig
    raise ProcedureRefused(f"could not reach the start pressures {targets_bar_abs} bar abs within {timeout_s:g} s "
                           f"(now {m.p1_abs_bar:.2f}, {m.p2_abs_bar:.2f}): supply or valves?")


def hold(ctx: ProcedureContext, duration_s: float, log: np.ndarray | None = None) -> Steps:
    """Every valve closed for duration_s; each tick's (t, theta, p1, p2 abs) into a row of `log`
    (ctx.ticks(duration_s) rows)."""
    closed = ctx.io.closed_signals
    for i in range(ctx.ticks(duration_s)):
        m = yield closed
        if log is not None:
            log[i, 0] = ctx.k * ctx.period_s
            log[i, 1] = m.theta_rad
            log[i, 2] = m.p1_abs_bar
            log[i, 3] = m.p2_abs_bar


def _slope(t: np.ndarray, y: np.ndarray) -> float:
    return float(np.polyfit(t, y, 1)[0]) if t.size >= 2 else math.nan


def expected_slope_bar_s(rp: ResolvedParams, plan: ValveTestPlan, p_abs_bar: float, theta_rad: float,
                         omega_rad_s: float = 0.0) -> float:
    v, dv = muscle_volume_m3(theta_rad, rp.plant.joint, plan.muscle)
    return expected_pressure_slope_pa_s(rp.plant, p_abs_bar * 1e5, v, dv * omega_rad_s, *_open_counts(plan)) * 1e-5


def _open_counts(plan: ValveTestPlan) -> tuple[float, float]:
    """(inlets, exhausts) open while the plan's signal is on: one inlet, or one exhaust pair."""
    signals = np.zeros(N_SIGNALS, dtype=np.int64)
    signals[signal_index(plan.muscle, plan.signal)] = 1
    return open_valve_counts(signals, plan.muscle)


def check_valve_plan(rp: ResolvedParams, plan: ValveTestPlan, theta_rad: float,
                     limit_bar_abs: float = CLAMP_PRESSURE_BAR_ABS) -> float:
    """The pressure the plan would end at by the model; refused if past the limit."""
    p0 = plan.start_pressure()
    atm = rp.plant.pneu.atm_pa * 1e-5
    if not atm + 0.2 <= p0 <= limit_bar_abs:
        raise ProcedureRefused(f"valve test start pressure {p0:g} bar abs outside [{atm + 0.2:g}, {limit_bar_abs:g}] bar abs")
    volume = muscle_volume_m3(theta_rad, rp.plant.joint, plan.muscle)[0]
    p = pressure_after_s(rp.plant, p0 * 1e5, volume, plan.pulses * plan.pulse_s, *_open_counts(plan)) * 1e-5
    if p > limit_bar_abs:
        raise ProcedureRefused(f"valve test would reach {p:.2f} bar abs > {limit_bar_abs:g} bar abs: "
                          "use fewer or shorter pulses or a lower start pressure")
    return p


def run_valve_test(executor: Executor, rp: ResolvedParams, plan: ValveTestPlan, period_s: float,
                   stop: threading.Event) -> dict:
    io = executor.io
    idx = signal_index(plan.muscle, plan.signal)
    if io.interlock.tripped:
        raise ProcedureTripped(reset_first(io.interlock.trip_record))
    predicted_end = check_valve_plan(rp, plan, io.m.theta_rad)  # the last measurement (the idle monitor's)
    p0 = plan.start_pressure()
    on_ticks = max(3, int(round(plan.pulse_s / period_s)))
    off_ticks = max(1, int(round(plan.gap_s / period_s)))
    n_log = plan.pulses * (on_ticks + off_ticks)
    log_t, log_theta, log_p = np.zeros(n_log), np.zeros(n_log), np.zeros(n_log)
    log_sig = np.zeros(n_log, dtype=np.int64)
    windows = np.zeros((plan.pulses, 2), dtype=np.int64)
    logged = np.zeros(2, dtype=np.int64)  # (samples, pulses) logged

    def steps(ctx: ProcedureContext) -> Steps:
        yield from preset(ctx, (p0, p0))
        yield from hold(ctx, 0.1)
        pulse = np.zeros(N_SIGNALS, dtype=np.int64)
        pulse[idx] = 1
        closed = io.closed_signals
        stopped_at_limit = False
        n = 0
        for pulse_i in range(plan.pulses):
            start = n
            for j in range(on_ticks + off_ticks):
                is_on = j < on_ticks and not stopped_at_limit
                m = yield pulse if is_on else closed
                p = m.p1_abs_bar if plan.muscle == 1 else m.p2_abs_bar
                log_t[n] = ctx.k * period_s
                log_theta[n] = m.theta_rad
                log_p[n] = p
                log_sig[n] = 1 if is_on else 0
                n += 1
                if p >= CLAMP_PRESSURE_BAR_ABS:
                    stopped_at_limit = True
            # samples taken while the valve was fully open: the ones after the first command
            # tick (valve delay < one period) up to the tick after the last command
            windows[pulse_i, 0], windows[pulse_i, 1] = start + 1, start + on_ticks + 1
            logged[0], logged[1] = n, pulse_i + 1
            if stopped_at_limit:
                break
        yield from hold(ctx, 0.05)
        return stopped_at_limit

    max_s = PRESET_TIMEOUT_S + 0.15 + plan.pulses * (on_ticks + off_ticks) * period_s + 1.0
    program = ProcedureProgram("valve_test", steps, rp, period_s, max_s, io)
    stopped_at_limit, outcome = run_procedure(executor, program, stop)
    n, n_pulses = (int(x) for x in logged)
    t, th, p = log_t[:n], log_theta[:n], log_p[:n]
    omega = np.gradient(th, t) if t.size > 1 else np.zeros_like(t)
    pulses = []
    for a, b in windows[:n_pulses].tolist():
        b = min(b, t.size)
        if b - a < 2:
            continue
        measured = _slope(t[a:b], p[a:b])
        expected = float(np.mean([expected_slope_bar_s(rp, plan, p[i], th[i], omega[i]) for i in range(a, b)]))
        pulses.append({"slope_bar_s": measured, "expected_bar_s": expected})
    measured = float(np.mean([x["slope_bar_s"] for x in pulses])) if pulses else math.nan
    expected = float(np.mean([x["expected_bar_s"] for x in pulses])) if pulses else math.nan
    ratio = measured / expected if pulses and expected != 0.0 else math.nan
    passed = bool(math.isfinite(ratio) and abs(ratio - 1.0) <= plan.tolerance and not stopped_at_limit)
    return {
        "muscle": plan.muscle, "signal": plan.signal, "pressure_slope_bar_s": measured,
        "expected_slope_bar_s": expected, "ratio": ratio, "tolerance": plan.tolerance, "pass": passed,
        "start_bar_abs": plan.start_pressure(), "predicted_end_bar_abs": predicted_end,
        "stopped_at_limit": stopped_at_limit, "pulses": pulses,
        "samples": {"t_s": t.tolist(), "p_bar_abs": p.tolist(), "signal": log_sig[:n].tolist()},
        "loop": outcome.loop, "outcome": outcome,
    }


def run_leak_test(executor: Executor, rp: ResolvedParams, plan: LeakTestPlan, period_s: float,
                  stop: threading.Event) -> dict:
    io = executor.io
    if not 1.2 <= plan.fill_bar_abs <= CLAMP_PRESSURE_BAR_ABS:
        raise ProcedureRefused(f"leak test fill pressure {plan.fill_bar_abs:g} bar abs outside [1.2, {CLAMP_PRESSURE_BAR_ABS:g}]")
    if io.interlock.tripped:
        raise ProcedureTripped(reset_first(io.interlock.trip_record))
    program = ProcedureProgram("leak_test", lambda ctx: steps(ctx), rp, period_s,
                               PRESET_TIMEOUT_S + plan.settle_s + plan.hold_s + 1.0, io)
    log = np.zeros((program.ctx.ticks(plan.hold_s), 4))  # (t, theta, p1, p2 abs) per tick of the hold

    def steps(ctx: ProcedureContext) -> Steps:
        yield from preset(ctx, (plan.fill_bar_abs, plan.fill_bar_abs))
        yield from hold(ctx, plan.settle_s)
        yield from hold(ctx, plan.hold_s, log)

    _, outcome = run_procedure(executor, program, stop)
    t, th, p1, p2 = log.T
    n = rp.plant.pneu.n
    result: dict = {"fill_bar_abs": plan.fill_bar_abs, "hold_s": plan.hold_s, "tolerance_bar_s": plan.tolerance_bar_s}
    judged = (1, 2) if plan.muscle is None else (plan.muscle,)
    passed, slope = True, math.inf
    for muscle in (1, 2):
        p = (p1, p2)[muscle - 1]
        v0 = muscle_volume_m3(th[0], rp.plant.joint, muscle)[0]
        q = np.array([closed_muscle_invariant_pa(p[i] * 1e5, muscle_volume_m3(th[i], rp.plant.joint, muscle)[0], v0, n)
                      for i in range(t.size)]) * 1e-5
        decay = -_slope(t, q)
        ok = decay <= plan.tolerance_bar_s
        if muscle in judged:
            passed, slope = passed and ok, min(slope, -decay)
        result[f"muscle{muscle}"] = {"decay_bar_s": decay, "start_bar_abs": float(p[0]), "end_bar_abs": float(p[-1]),
                                     "pass": bool(ok)}
    result["muscle"] = plan.muscle
    result["pressure_slope_bar_s"] = slope
    result["pass"] = bool(passed)
    result["samples"] = {"t_s": t.tolist(), "p1_bar_abs": p1.tolist(), "p2_bar_abs": p2.tolist()}
    result["loop"], result["outcome"] = outcome.loop, outcome
    return result
