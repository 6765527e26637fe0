"""The experiments on the physical pendulum (§4.3), simulated under the rig's conditions.

What the rig had and the thesis's simulations did not:
- the bang-bang levels of Table 4.4 (pressure-dependent, tuned on the rig, L1479-1492);
- no velocity sensor: the encoder angle (4096 counts/rev) differentiated to first order and
  low-passed at 10 Hz (4.6-4.9, §4.3.1);
- servo gains retuned for the filtered velocity. The thesis prints no values (L1444: "manually
  tuned in such a way that stability is still ensured and control actions are minimized
  without affecting the tracking accuracy"; L1171, L855 likewise), so we apply that rule
  ourselves: on a small (kp, kd) grid, each pair run at the Table 4.5 frequencies with their
  calculated p_s, the stable pair of least summed valve action among those whose worst RMS
  tracking error is no larger than that of the untuned gains (the base configuration's kp,
  kd, always part of the grid) under the same conditions;
- the pressure sensors' accuracy, "about 20 mbar" (L794): a fixed error per sensor, drawn once
  per run within +-20 mbar; the card's 12-bit converter (the AT-MIO-16E-10's) over the 0-10 V
  input range. The thesis gives no figure for the sensors' noise (L1403 only says there is
  some): none is added, and the `sensor_noise` runs show what white noise would do;
- the initial trajectory of Figure 4.18: from rest at 0 deg to the start point over
  `APPROACH_S` with a raised p_s, held for `HOLD_S`, then the sine (L1459-1461). Times below
  are counted from the start of the sine, as the thesis's figures are.

The experiments: Table 4.5 (optimal p_s from a sweep), Figure 4.19 (the amplitude's effect),
Figure 4.20 (valve action at 19 and 30 Nm), Figure 4.21 (free swing after 10 s), Figures
4.15/4.16 (unfiltered against filtered velocity) and Figure 4.18 (the initial trajectory);
and the exhaust silencer (L742-747, L1446-1457: it "obstructs the dynamic performance of the
muscle deflation") with the thesis's remedies, more outlet valves or a lower initial pressure.
The thesis prints no conductance for its silencer, so two are tried against the four outlet
valves' 4 x 25 = 100 Std.l/min/bar.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.params import calculated_ps_for
from ppam_core.records import COLUMNS, SIGNAL_COLUMNS
from ppam_core.signals import valve_counts_of
from ppam_core.studies.executor import ProgressFn, map_tasks
from ppam_core.studies.free_oscillation import run_and_measure_free_swing
from ppam_core.studies.grids import PS_RANGE_NM, TABLE_4_5_FREQUENCIES_HZ
from ppam_core.studies.runs import SIMULATIONS, SimPoint, SimTask, idle_intervals_s, muscle_valves_open
from ppam_core.studies.sweep import argmin_ps, ps_grid_nm
from ppam_core.studies.thesis import FIGURE_4_21_HZ, TABLE_4_5

APPROACH_S = 1.0
HOLD_S = 1.0
APPROACH_PS_NM = 30.0  # raised during the initial trajectory to shorten the settling (L1461)
SINE_START_S = APPROACH_S + HOLD_S
SINE_S = 6.0  # the sine part of every run; energy from 2 s into it (L1477)
ENERGY_AFTER_SINE_START_S = 2.0

TUNING_HZ = 1.75  # the tracking experiment of §4.3.1 (L1405), Figures 4.15/4.16
GAIN_KP = (200.0, 300.0, 400.0, 600.0, 800.0)
GAIN_KD = (5.0, 10.0, 15.0, 20.0, 40.0)
STABLE_MAX_ERROR_DEG = 2.0

AMPLITUDE_HZ = 1.75
AMPLITUDES_DEG = (5.0, 7.5, 10.0)  # Figure 4.19's amplitude comparison (values not printed)
FIG_4_20_HZ = 1.75
FIG_4_20_PS_NM = (19.0, 30.0)  # "a wrong and the optimal value" (L1506)
FIG_4_20_WINDOW_S = (1.32, 1.7)  # no valve action at 19 Nm there (L1506)
FREE_HZ = 1.75
FREE_PS_NM = tuple(sorted(FIGURE_4_21_HZ))
FREE_CONTROL_S = 10.0  # "after a controlled period of 10 seconds"
FREE_OBSERVE_S = 2.5
VELOCITY_PS_NM = 14.0  # Figure 4.15: "a sine wave with a frequency of 1.75 Hz ... p_s = 14 Nm" (L1405)
PRESSURE_ACCURACY_MBAR = 20.0  # CPC100AFC: "an accuracy of about 20 mbar" (L794)
ADC_BITS = 12  # the AT-MIO-16E-10's converter
SENSOR_NOISE_HZ = 1.75
SENSOR_NOISE_MBAR = (0.0, 5.0, 10.0, 20.0)
# Figure 4.17's experiment (Figure 4.15's: 1.75 Hz, p_s 14 Nm), whose first period the silencer
# spoilt: from the approach's raised pressure "a pressure much lower ... is needed" (L1446-1450)
SILENCER_HZ = TUNING_HZ
SILENCER_PS_NM = VELOCITY_PS_NM
SILENCER_C = (None, 100.0, 50.0)  # Std.l/min/bar; None = no silencer
OUTLET_VALVES = (4, 8)  # the thesis's 2 signals x 2 valves, and twice as many (L1457)
LOW_APPROACH_PS_NM = 15.0  # the other remedy: a lower initial pressure (L1457)


def rig_conditions(base: ExperimentConfig, kp: float, kd: float) -> ExperimentConfig:
    """`base` under the rig's conditions with the given servo gains."""
    return with_updates(base, {
        "controller": {"bangbang": {"table": "4.4"}, "kp": kp, "kd": kd, "ki": 0.0,
                       "velocity_filter": True, "velocity_cutoff_hz": 10.0},
        "sensors": {"ideal": False, "pressure_accuracy_mbar": PRESSURE_ACCURACY_MBAR, "adc_bits": ADC_BITS},
        "trajectory": {"initial_angle_deg": 0.0, "approach_s": APPROACH_S, "hold_s": HOLD_S,
                       "approach_ps_nm": APPROACH_PS_NM, "offset_deg": 0.0},
    })


def experiment_config(rig: ExperimentConfig, frequency_hz: float, ps_nm: float,
                      amplitude_deg: float = 5.0, sine_s: float = SINE_S,
                      release_after_s: float | None = None) -> ExperimentConfig:
    """One sine experiment on the (simulated) rig: initial trajectory, then `sine_s` of sine."""
    release = None if release_after_s is None else SINE_START_S + release_after_s
    return with_updates(rig, {
        "trajectory": {"kind": "sine", "frequency_hz": frequency_hz, "amplitude_deg": amplitude_deg,
                       "release_s": release},
        "controller": {"ps_mode": "constant", "ps_nm": ps_nm},
        "run": {"duration_s": SINE_START_S + sine_s},
        "energy": {"start_s": SINE_START_S + min(ENERGY_AFTER_SINE_START_S, sine_s / 2)},
    })


def _col(records: np.ndarray, name: str) -> np.ndarray:
    return records[:, COLUMNS.index(name)]


def valve_ms_in_window(records: np.ndarray, muscle: int, t_from_s: float, t_to_s: float) -> float:
    """Open-valve time of one muscle between two times (each valve counted, eq 3.23)."""
    t = _col(records, "t_s")
    keep = (t >= t_from_s) & (t < t_to_s)
    inlets, exhausts = valve_counts_of(records[:, SIGNAL_COLUMNS], muscle)
    count = inlets + exhausts
    ts = float(t[1] - t[0])
    return float(count[keep].sum() * ts * 1e3)


@dataclass(frozen=True)
class GainTrial:
    """One (kp, kd) pair over the tuning frequencies: the worst tracking, the summed effort."""

    kp: float
    kd: float
    rms_error_deg: float  # the largest over the frequencies
    max_error_deg: float
    valve_total_ms: float  # per period, both muscles, summed over the frequencies
    exergy_in_j: float  # likewise


@dataclass(frozen=True)
class SweepPoint:
    ps_nm: float
    exergy_in_j: float
    valve_total_ms: float
    rms_error_deg: float


@dataclass(frozen=True)
class OptimumRow:
    frequency_hz: float
    amplitude_deg: float
    ps_calculated_nm: float
    ps_optimal_exergy_nm: float
    ps_optimal_valve_nm: float
    exergy_at_optimum_j: float
    thesis: tuple[tuple[float, float], float, float] | None  # Table 4.5: ((exp. low, high), calculated, simulated)
    rows: list[SweepPoint]


@dataclass(frozen=True)
class ValveWindow:
    ps_nm: float
    window_valve_ms: float  # muscle 1 in FIG_4_20_WINDOW_S (from the sine start)
    window_valve_ms_both: float  # both muscles
    longest_idle_s: tuple[float, float]  # muscle 1, from the sine start
    mean_p1_abs_bar: float


@dataclass(frozen=True)
class FreeSwing:
    ps_nm: float
    measured_hz: float
    thesis_hz: float
    relative_difference: float


@dataclass(frozen=True)
class VelocityCase:
    label: str
    filtered: bool
    kp: float
    kd: float
    velocity_noise_rms_deg_s: float  # used velocity - true velocity, accounted window
    valve_total_ms: float  # per period
    full_valves_fraction: float  # share of samples with 4 exhausts or 2 inlets open (either muscle)
    rms_error_deg: float


@dataclass(frozen=True)
class InitialTrajectory:
    first_period_max_error_deg: float
    regime_max_error_deg: float
    p1_at_sine_start_bar: float  # gauge, as the approach left it
    p1_required_at_sine_start_bar: float
    full_exhaust_s_first_period: float  # muscle 1 with all 4 exhausts open in the first period


@dataclass(frozen=True)
class SensorNoiseCase:
    noise_mbar: float
    rms_error_deg: float
    valve_total_ms: float  # per period
    exergy_in_j: float  # per period


@dataclass(frozen=True)
class SilencerCase:
    silencer_c: float | None  # Std.l/min/bar, None = no silencer
    outlet_valves: int  # per muscle
    approach_ps_nm: float
    ps_nm: float
    first_period_max_error_deg: float
    regime_rms_error_deg: float
    full_exhaust_s_first_period: float  # muscle 1 with both exhaust signals (all its outlet valves) open
    exergy_in_j: float  # per period, accounted window
    valve_total_ms: float


@dataclass(frozen=True)
class RigChirpCase:
    """The chirp of §4.2.2.2 (1.5 -> 2 Hz) under the rig's conditions, after the initial
    trajectory: constant p_s against online p_s (L1552: done in simulation only)."""

    label: str
    ps_mode: str
    ps_mean_nm: float
    rms_error_deg: float
    max_error_deg: float
    exergy_in_j: float  # per period, over the sweep
    valve_total_ms: float


@dataclass(frozen=True)
class RigExperimentsResult:
    gains: list[GainTrial]
    kp: float  # the retuned gains
    kd: float
    untuned_kp: float
    untuned_kd: float
    table45: list[OptimumRow]
    amplitudes: list[OptimumRow]
    valve_windows: list[ValveWindow]
    free_swings: list[FreeSwing]
    velocity: list[VelocityCase]
    initial: InitialTrajectory
    sensor_noise: list[SensorNoiseCase]
    silencer: list[SilencerCase]
    chirp: list[RigChirpCase]
    records: dict[str, np.ndarray] = field(repr=False)  # plotted runs -> records (COLUMNS)

    def to_json(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "records"}
        return {"sine_start_s": SINE_START_S, **_jsonable(d)}


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x):
        return _jsonable(dataclasses.asdict(x))
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


def _gain_trial(kp: float, kd: float, pts: Sequence[SimPoint]) -> GainTrial:
    return GainTrial(kp, kd, max(p.rms_error_deg for p in pts), max(p.max_error_deg for p in pts),
                     sum(p.total("valve_in_ms") + p.total("valve_out_ms") for p in pts),
                     sum(p.total("exergy_in_j") for p in pts))


def choose_gains(trials: Sequence[GainTrial], untuned: GainTrial) -> GainTrial:
    """L1444's rule: stable, tracking no worse than the untuned gains, least valve action."""
    ok = [g for g in trials
          if g.max_error_deg < STABLE_MAX_ERROR_DEG and g.rms_error_deg <= untuned.rms_error_deg + 1e-12]
    if not ok:
        raise ValueError(f"no stable gain pair of the grid tracks within {untuned.rms_error_deg:.3f} deg RMS")
    return min(ok, key=lambda g: (g.valve_total_ms, g.kd, g.kp))


def _optimum(frequency_hz: float, amplitude_deg: float, ps_calc: float, ps_values: Sequence[float],
             points: Sequence[SimPoint]) -> OptimumRow:
    rows = [SweepPoint(ps, p.total("exergy_in_j"), p.total("valve_in_ms") + p.total("valve_out_ms"), p.rms_error_deg)
            for ps, p in zip(ps_values, points, strict=True)]
    best_x = argmin_ps(rows, "exergy_in_j")
    thesis = TABLE_4_5.get(frequency_hz) if amplitude_deg == 5.0 else None
    return OptimumRow(frequency_hz, amplitude_deg, ps_calc, best_x, argmin_ps(rows, "valve_total_ms"),
                      next(r.exergy_in_j for r in rows if r.ps_nm == best_x), thesis, rows)


def _velocity_case(label: str, filtered: bool, kp: float, kd: float, pt: SimPoint, cfg: ExperimentConfig) -> VelocityCase:
    rec = _records(pt)
    t = _col(rec, "t_s")
    w = t >= cfg.energy.start_s
    omega_true = _col(rec, "omega_rad_s")
    used = _col(rec, "omega_used_rad_s")  # the first difference of the encoder angle, filtered or not
    noise = math.degrees(float(np.sqrt(np.mean((used[w] - omega_true[w]) ** 2))))
    full = np.zeros(t.shape, dtype=bool)
    for m in (1, 2):
        inlets, exhausts = valve_counts_of(rec[:, SIGNAL_COLUMNS], m)
        full |= (inlets == 2) | (exhausts == 4)
    return VelocityCase(label, filtered, kp, kd, noise, pt.total("valve_in_ms") + pt.total("valve_out_ms"),
                        float(np.mean(full[w])), pt.rms_error_deg)


def _records(pt: SimPoint) -> np.ndarray:
    if pt.records is None:
        raise ValueError("a plotted run came back without its records")
    return pt.records


def _valve_window(ps_nm: float, rec: np.ndarray, atm_bar: float) -> ValveWindow:
    """Figure 4.20's figures for one run: valve time in 1.32-1.7 s and muscle 1's longest idle stretch."""
    t = _col(rec, "t_s") - SINE_START_S
    lo, hi = FIG_4_20_WINDOW_S
    sine = t >= 0.0
    idle = idle_intervals_s(t[sine], muscle_valves_open(rec[sine], 1))
    longest = max(idle, key=lambda iv: iv[1] - iv[0]) if idle else (math.nan, math.nan)
    m1 = valve_ms_in_window(rec, 1, SINE_START_S + lo, SINE_START_S + hi)
    both = m1 + valve_ms_in_window(rec, 2, SINE_START_S + lo, SINE_START_S + hi)
    return ValveWindow(ps_nm, m1, both, longest, float(np.mean(_col(rec, "p1_bar")[sine])) + atm_bar)


def _initial(rec: np.ndarray, cfg: ExperimentConfig, frequency_hz: float) -> InitialTrajectory:
    t = _col(rec, "t_s")
    err = np.degrees(np.abs(_col(rec, "theta_des_rad") - _col(rec, "theta_rad")))
    period = 1.0 / frequency_hz
    first = (t >= SINE_START_S) & (t < SINE_START_S + period)
    regime = t >= cfg.energy.start_s
    k0 = int(np.searchsorted(t, SINE_START_S))
    _, ex = valve_counts_of(rec[:, SIGNAL_COLUMNS], 1)
    ts = float(t[1] - t[0])
    return InitialTrajectory(float(err[first].max()), float(err[regime].max()), float(_col(rec, "p1_bar")[k0]),
                             float(_col(rec, "p1_des_bar")[k0 + 1]), float(np.sum(ex[first] == 4) * ts))


def sensor_noise_cases(rig: ExperimentConfig, ps_nm: float | None, executor: Any = None,
                       progress: ProgressFn | None = None) -> list[SensorNoiseCase]:
    """The SENSOR_NOISE_HZ experiment at ps_nm (None: the calculated p_s) with each white noise
    on the pressure readings."""
    ps = calculated_ps_for(experiment_config(rig, SENSOR_NOISE_HZ, 20.0)) if ps_nm is None else ps_nm
    pts = map_tasks(executor, SIMULATIONS, [
        SimTask(experiment_config(with_updates(rig, {"sensors": {"pressure_noise_mbar": n}}), SENSOR_NOISE_HZ, ps))
        for n in SENSOR_NOISE_MBAR], progress)
    return [SensorNoiseCase(n, p.rms_error_deg, p.total("valve_in_ms") + p.total("valve_out_ms"), p.total("exergy_in_j"))
            for n, p in zip(SENSOR_NOISE_MBAR, pts, strict=True)]


def silencer_cases(rig: ExperimentConfig, ps: float = SILENCER_PS_NM, executor: Any = None,
                   progress: ProgressFn | None = None, silencer_c: Sequence[float | None] = SILENCER_C,
                   outlet_valves: Sequence[int] = OUTLET_VALVES) -> list[SilencerCase]:
    """The SILENCER_HZ experiment at p_s `ps` with each silencer and outlet-valve count, and
    with each silencer from a lower initial pressure (L1457)."""
    variants = [(c, v, APPROACH_PS_NM) for c in silencer_c for v in outlet_valves]
    variants += [(c, outlet_valves[0], LOW_APPROACH_PS_NM) for c in silencer_c if c is not None]
    cfgs = [experiment_config(with_updates(rig, {
        "model": {"pneumatics": {"exhaust_silencer_c": c, "exhaust_valves_per_muscle": v}},
        "trajectory": {"approach_ps_nm": ps0}}), SILENCER_HZ, ps) for c, v, ps0 in variants]
    pts = map_tasks(executor, SIMULATIONS, [SimTask(c, keep_records=True) for c in cfgs], progress)
    cases = []
    for (c, v, ps0), cfg, pt in zip(variants, cfgs, pts, strict=True):
        first = _initial(_records(pt), cfg, SILENCER_HZ)
        cases.append(SilencerCase(c, v, ps0, ps, first.first_period_max_error_deg, pt.rms_error_deg,
                                  first.full_exhaust_s_first_period, pt.total("exergy_in_j"),
                                  pt.total("valve_in_ms") + pt.total("valve_out_ms")))
    return cases


def rig_chirp_config(rig: ExperimentConfig, ps_mode: str) -> ExperimentConfig:
    """The chirp of ppam_core.studies.chirp after the rig's initial trajectory (approach, hold)."""
    from ppam_core.studies import chirp

    return with_updates(chirp.chirp_config(rig, ps_mode), {
        "run": {"duration_s": SINE_START_S + chirp.DURATION_S},
        "energy": {"start_s": SINE_START_S + chirp.ENERGY_START_S},
    })


def rig_chirp_cases(rig: ExperimentConfig, executor: Any = None, progress: ProgressFn | None = None
                    ) -> list[RigChirpCase]:
    from ppam_core.studies.chirp import case_label

    modes = ("constant", "online")
    pts = map_tasks(executor, SIMULATIONS, [SimTask(rig_chirp_config(rig, m)) for m in modes], progress)
    return [RigChirpCase(case_label(m, 0.0), m, pt.ps_mean_nm, pt.rms_error_deg, pt.max_error_deg,
                         pt.total("exergy_in_j"), pt.total("valve_in_ms") + pt.total("valve_out_ms"))
            for m, pt in zip(modes, pts, strict=True)]


def run_rig_experiments(
    base: ExperimentConfig,
    gain_kp: Sequence[float] = GAIN_KP,
    gain_kd: Sequence[float] = GAIN_KD,
    frequencies_hz: Sequence[float] = TABLE_4_5_FREQUENCIES_HZ,
    ps_range_nm: tuple[float, float, float] = PS_RANGE_NM,
    amplitudes_deg: Sequence[float] = AMPLITUDES_DEG,
    executor: Any = None,
    progress: ProgressFn | None = None,
) -> RigExperimentsResult:
    # 1. retune the servo gains for the filtered velocity (L1444)
    ps_calc = {f: calculated_ps_for(experiment_config(rig_conditions(base, base.controller.kp, base.controller.kd), f, 20.0))
               for f in frequencies_hz}
    untuned = (base.controller.kp, base.controller.kd)
    grid = [(kp, kd) for kp in gain_kp for kd in gain_kd]
    grid += [untuned] if untuned not in grid else []
    tune_pts = map_tasks(executor, SIMULATIONS, [
        SimTask(experiment_config(rig_conditions(base, kp, kd), f, ps_calc[f]))
        for kp, kd in grid for f in frequencies_hz], progress)
    nf = len(frequencies_hz)
    trials = [_gain_trial(kp, kd, tune_pts[i * nf:(i + 1) * nf]) for i, (kp, kd) in enumerate(grid)]
    chosen = choose_gains(trials, trials[grid.index(untuned)])
    rig = rig_conditions(base, chosen.kp, chosen.kd)

    # 2. the sweeps, the velocity runs and the free swings with those gains, in one batch
    ps_values = ps_grid_nm(*ps_range_nm)
    sweep_keys = [(f, 5.0) for f in frequencies_hz] + [(AMPLITUDE_HZ, a) for a in amplitudes_deg if a != 5.0]
    tasks: list[SimTask] = [SimTask(experiment_config(rig, f, ps, a)) for f, a in sweep_keys for ps in ps_values]
    n_sweep = len(tasks)
    default_gains = rig_conditions(base, *untuned)
    velocity_cfgs = [
        ("unfiltered, default gains (Figure 4.15)", False, *untuned,
         with_updates(default_gains, {"controller": {"velocity_filter": False}})),
        ("filtered, default gains", True, *untuned, default_gains),
        ("filtered, retuned gains (Figure 4.16)", True, chosen.kp, chosen.kd, rig),
    ]
    velocity_runs = [experiment_config(c, TUNING_HZ, VELOCITY_PS_NM) for *_, c in velocity_cfgs]
    tasks += [SimTask(c, keep_records=True) for c in velocity_runs]
    points = map_tasks(executor, SIMULATIONS, tasks, progress)
    free_cfgs = [experiment_config(rig, FREE_HZ, ps, sine_s=FREE_CONTROL_S + FREE_OBSERVE_S,
                                   release_after_s=FREE_CONTROL_S) for ps in FREE_PS_NM]
    free = map_tasks(executor, run_and_measure_free_swing, [SimTask(c, keep_records=True) for c in free_cfgs], progress)

    optima = []
    for i, (f, a) in enumerate(sweep_keys):
        chunk = points[i * len(ps_values):(i + 1) * len(ps_values)]
        optima.append(_optimum(f, a, calculated_ps_for(experiment_config(rig, f, 20.0, a)), ps_values, chunk))
    records: dict[str, np.ndarray] = {}
    velocity = []
    for k, ((label, filtered, kp, kd, _), cfg) in enumerate(zip(velocity_cfgs, velocity_runs, strict=True)):
        pt = points[n_sweep + k]
        records[f"velocity_{k}"] = _records(pt)
        velocity.append(_velocity_case(label, filtered, kp, kd, pt, cfg))
    swings = []
    for ps, (pt, measured, _amp) in zip(FREE_PS_NM, free, strict=True):
        thesis = FIGURE_4_21_HZ[ps]
        swings.append(FreeSwing(ps, measured, thesis, (measured - thesis) / thesis))
        records[f"free_ps{ps:g}"] = _records(pt)

    # 3. Figure 4.20: the thesis's wrong and optimal p_s, and our own optimum at that frequency
    ours = next((o.ps_optimal_exergy_nm for o in optima if o.frequency_hz == FIG_4_20_HZ and o.amplitude_deg == 5.0),
                None)
    ps_420 = list(FIG_4_20_PS_NM) + ([ours] if ours is not None and ours not in FIG_4_20_PS_NM else [])
    cfgs_420 = [experiment_config(rig, FIG_4_20_HZ, ps) for ps in ps_420]
    pts_420 = map_tasks(executor, SIMULATIONS, [SimTask(c, keep_records=True) for c in cfgs_420], progress)
    windows = []
    for ps, pt in zip(ps_420, pts_420, strict=True):
        rec = _records(pt)
        records[f"fig_4_20_ps{ps:g}"] = rec
        windows.append(_valve_window(ps, rec, base.model.pneumatics.atm_bar_abs))
    initial = _initial(records[f"fig_4_20_ps{ps_420[0]:g}"], cfgs_420[0], FIG_4_20_HZ)

    # 4. white noise on the pressures, and the silencer with the thesis's remedies, at our optima
    optimum = {o.frequency_hz: o.ps_optimal_exergy_nm for o in optima if o.amplitude_deg == 5.0}
    noise = sensor_noise_cases(rig, optimum.get(SENSOR_NOISE_HZ), executor, progress)
    silencer = silencer_cases(rig, SILENCER_PS_NM, executor, progress)
    chirp = rig_chirp_cases(rig, executor, progress)
    return RigExperimentsResult(
        gains=trials, kp=chosen.kp, kd=chosen.kd, untuned_kp=untuned[0], untuned_kd=untuned[1],
        table45=[o for o in optima if o.amplitude_deg == 5.0],
        amplitudes=[o for o in optima if o.frequency_hz == AMPLITUDE_HZ],
        valve_windows=windows, free_swings=swings, velocity=velocity, initial=initial, sensor_noise=noise,
        silencer=silencer, chirp=chirp, records=records,
    )
