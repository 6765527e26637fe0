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
past the 4 bar abs clamp; they stop at the clamp if the model was optimistic.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from hardware.interlock import CLAMP_PRESSURE_BAR_ABS
from hardware.rig_io import Measurement, RigIO
from ppam_core.bangbang import BangBangLevels, bangbang_update
from ppam_core.params import ResolvedParams
from ppam_core.records import COLUMNS, OMEGA, P1, P2, SIGNAL_COLUMNS, T_S, THETA
from ppam_core.signals import N_SIGNALS, open_valve_counts, signal_index, write_valve_counts
from ppam_core.valve_model import closed_muscle_invariant_pa, expected_pressure_slope_pa_s, muscle_volume_m3, pressure_after_s
from server.control.errors import ProcedureRefused, ProcedureTripped, reset_first, trip_cause
from server.control.plans import LeakTestPlan, ValveTestPlan
from server.control.rt_loop import Heartbeat, check_period, tick_clock, watchdog_timeout_s


class Ticker:
    """Deadline-scheduled ticks through the guarded rig, with the watchdog's heartbeat."""

    def __init__(self, io: RigIO, period_s: float, stop: threading.Event, heartbeat: Heartbeat):
        check_period(period_s)
        self.io, self.period_s, self.stop, self.hb = io, period_s, stop, heartbeat
        io.rig.configure_period(period_s)
        load_kernels()  # a first call compiles or loads from the cache: never under the watchdog
        self.clock = tick_clock(io.rig, period_s, heartbeat.clock)
        self.hb.arm(watchdog_timeout_s(io.rig, period_s))
        self.clock.start()
        self.k = 0
        self._log: list[tuple] = []  # per tick: measured theta, omega, p1, p2 (abs) and the 8 signals written


    def tick(self, signals: np.ndarray) -> Measurement:
        self.clock.wait()
        m = self.io.measure()
        if m.tripped:
            self.io.apply(self.io.safe_signals)
            raise ProcedureTripped(f"interlock tripped during the test: {trip_cause(self.io.interlock.trip_record)}")
        if self.stop.is_set():
            self.io.apply(self.io.closed_signals)
            raise ProcedureRefused("test stopped")
        out = self.io.apply(signals)
        self._log.append((m.theta_rad, m.omega_rad_s, m.p1_abs_bar, m.p2_abs_bar, *out.tolist()))
        self.hb.beat()
        self.clock.advance(self.hb.ns)
        self.k += 1
        return m

    def close(self) -> None:
        self.hb.disarm()
        self.clock.stop()

    def record(self, atm_bar_abs: float) -> np.ndarray:
        """Every tick so far as rows of the run layout (ppam_core.records: measured angle, gauge
        pressures, the signals as written; what the test did not compute is NaN), so that the
        test stores as a run that `ppam identify` replays."""
        log = np.array(self._log, dtype=np.float64).reshape(-1, 12)
        rows = np.full((log.shape[0], len(COLUMNS)), np.nan)
        rows[:, T_S] = np.arange(log.shape[0]) * self.period_s
        rows[:, THETA], rows[:, OMEGA] = log[:, 0], log[:, 1]
        rows[:, P1], rows[:, P2] = log[:, 2] - atm_bar_abs, log[:, 3] - atm_bar_abs
        rows[:, SIGNAL_COLUMNS] = log[:, 4:]
        return rows


def load_kernels() -> None:
    """Call once, outside the watched ticks, every compiled kernel the procedures call per tick."""
    bangbang_update(0.0, 1.0, 0, 0, _preset_levels(0.03))
    write_valve_counts(np.zeros(N_SIGNALS, dtype=np.int64), 1, 0, 0)


def _preset_levels(band_bar: float) -> BangBangLevels:
    lv = (-0.15, -band_bar, -band_bar, band_bar, band_bar, 0.15)
    return BangBangLevels(lv, lv, math.inf)


def _preset(tk: Ticker, targets_bar_abs: tuple[float, float], band_bar: float = 0.03, timeout_s: float = 4.0) -> None:
    """Bring both muscles to the target absolute pressures with the bang-bang of Figure 3.2,
    its levels set to the band (one valve group within 0.15 bar, both beyond)."""
    levels = _preset_levels(band_bar)
    sig = np.zeros(N_SIGNALS, dtype=np.int64)
    counts = [(0, 0), (0, 0)]
    settled = 0
    for _ in range(int(timeout_s / tk.period_s)):
        m = tk.io.m if tk.k else tk.io.measure()
        ok = True
        for k, p in enumerate((m.p1_abs_bar, m.p2_abs_bar)):
            err = targets_bar_abs[k] - p
            counts[k] = bangbang_update(err, p, counts[k][0], counts[k][1], levels)
            write_valve_counts(sig, k + 1, counts[k][0], counts[k][1])
            if abs(err) > band_bar:
                ok = False
        settled = settled + 1 if ok else 0
        if settled >= 10:
            return
        tk.tick(sig)
    raise ProcedureRefused(f"could not reach the start pressures {targets_bar_abs} bar abs within {timeout_s:g} s "
                      f"(now {tk.io.m.p1_abs_bar:.2f}, {tk.io.m.p2_abs_bar:.2f}): supply or valves?")


def _hold(tk: Ticker, duration_s: float, log: list | None = None) -> None:
    closed = tk.io.closed_signals
    for _ in range(max(1, int(round(duration_s / tk.period_s)))):
        m = tk.tick(closed)
        if log is not None:
            log.append((tk.k * tk.period_s, m.theta_rad, m.p1_abs_bar, m.p2_abs_bar))


def _slope(t: np.ndarray, y: np.ndarray) -> float:
    return float(np.polyfit(t, y, 1)[0]) if t.size >= 2 else math.nan


def expected_slope_bar_s(rp: ResolvedParams, plan: ValveTestPlan, p_abs_bar: float, theta_rad: float,
                         omega_rad_s: float = 0.0) -> float:
    v, dv = muscle_volume_m3(theta_rad, rp.plant.joint, plan.muscle)
    return expected_pressure_slope_pa_s(rp.plant.pneu, p_abs_bar * 1e5, v, dv * omega_rad_s, *_open_counts(plan)) * 1e-5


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
    p = pressure_after_s(rp.plant.pneu, p0 * 1e5, volume, plan.pulses * plan.pulse_s, *_open_counts(plan)) * 1e-5
    if p > limit_bar_abs:
        raise ProcedureRefused(f"valve test would reach {p:.2f} bar abs > {limit_bar_abs:g} bar abs: "
                          "use fewer or shorter pulses or a lower start pressure")
    return p


def run_valve_test(io: RigIO, rp: ResolvedParams, plan: ValveTestPlan, period_s: float,
                   stop: threading.Event, heartbeat: Heartbeat) -> dict:
    idx = signal_index(plan.muscle, plan.signal)
    m0 = io.measure()
    if m0.tripped:
        raise ProcedureTripped(reset_first(io.interlock.trip_record))
    predicted_end = check_valve_plan(rp, plan, m0.theta_rad)
    tk = Ticker(io, period_s, stop, heartbeat)
    try:
        p0 = plan.start_pressure()
        _preset(tk, (p0, p0))
        _hold(tk, 0.1)
        on_ticks = max(3, int(round(plan.pulse_s / period_s)))
        off_ticks = max(1, int(round(plan.gap_s / period_s)))
        pulse = np.zeros(N_SIGNALS, dtype=np.int64)
        pulse[idx] = 1
        closed = io.closed_signals
        log_t, log_theta, log_p, log_sig = [], [], [], []
        windows = []
        stopped_at_limit = False
        for _ in range(plan.pulses):
            start = len(log_t)
            for j in range(on_ticks + off_ticks):
                is_on = j < on_ticks and not stopped_at_limit
                m = tk.tick(pulse if is_on else closed)
                p = m.p1_abs_bar if plan.muscle == 1 else m.p2_abs_bar
                log_t.append(tk.k * period_s)
                log_theta.append(m.theta_rad)
                log_p.append(p)
                log_sig.append(1 if is_on else 0)
                if p >= CLAMP_PRESSURE_BAR_ABS:
                    stopped_at_limit = True
            # samples taken while the valve was fully open: the ones after the first command
            # tick (valve delay < one period) up to the tick after the last command
            windows.append((start + 1, start + on_ticks + 1))
            if stopped_at_limit:
                break
        _hold(tk, 0.05)
    except ProcedureTripped as exc:
        exc.record = tk.record(rp.plant.pneu.atm_pa * 1e-5)  # an aborted test keeps its data
        raise
    finally:
        tk.close()
    record = tk.record(rp.plant.pneu.atm_pa * 1e-5)
    t = np.array(log_t)
    th = np.array(log_theta)
    p = np.array(log_p)
    omega = np.gradient(th, t) if t.size > 1 else np.zeros_like(t)
    pulses = []
    for a, b in windows:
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
        "samples": {"t_s": t.tolist(), "p_bar_abs": p.tolist(), "signal": log_sig},
        "record": record,
    }


def run_leak_test(io: RigIO, rp: ResolvedParams, plan: LeakTestPlan, period_s: float,
                  stop: threading.Event, heartbeat: Heartbeat) -> dict:
    if not 1.2 <= plan.fill_bar_abs <= CLAMP_PRESSURE_BAR_ABS:
        raise ProcedureRefused(f"leak test fill pressure {plan.fill_bar_abs:g} bar abs outside [1.2, {CLAMP_PRESSURE_BAR_ABS:g}]")
    if io.measure().tripped:
        raise ProcedureTripped(reset_first(io.interlock.trip_record))
    tk = Ticker(io, period_s, stop, heartbeat)
    log: list[tuple[float, float, float, float]] = []
    try:
        _preset(tk, (plan.fill_bar_abs, plan.fill_bar_abs))
        _hold(tk, plan.settle_s)
        _hold(tk, plan.hold_s, log)
    finally:
        tk.close()
    t, th, p1, p2 = np.array(log).T  # the log's (t, theta, p1, p2 abs) per tick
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
    return result
