"""One simulation as a unit of work for an executor: a task in, a small picklable result out."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ppam_core import plant as pl
from ppam_core.config import ExperimentConfig, load_config
from ppam_core.controller import holding_pressures_bar
from ppam_core.joint import muscle_geometry
from ppam_core.lockstep import LANES, simulate_many
from ppam_core.params import resolve
from ppam_core.records import COLUMNS, SIGNAL_COLUMNS
from ppam_core.signals import valve_counts_of
from ppam_core.simulate import SimulationResult, simulate
from ppam_core.studies.executor import Batched


@dataclass(frozen=True)
class SimTask:
    config: ExperimentConfig
    keep_records: bool = False  # the whole time series; only the few runs that are plotted need it
    # Figure 4.4: muscles closed at their equilibrium (theta = 0) pressures, then the pendulum is
    # moved to the trajectory's start and let go; otherwise SPEC §6's start (held at rest there).
    displaced_closed_start: bool = False


def displaced_closed_state(cfg: ExperimentConfig) -> np.ndarray:
    """Plant state after closing both muscles at theta = 0 and moving slowly to offset + amplitude.

    The pressures are the delta-p unit's at the hanging equilibrium (p_s / t_i, no gravity torque
    to hold). The move is slow, so isothermal: P_i V_i stays constant, the air mass is conserved
    and still at 293 K, which is what `plant.initial_state` assumes.
    """
    rp = resolve(cfg)
    theta0 = math.radians(cfg.trajectory.offset_deg + cfg.trajectory.amplitude_deg)
    atm_bar = cfg.model.pneumatics.atm_bar_abs
    gauge = []
    for muscle, p_eq in zip((1, 2), holding_pressures_bar(rp.controller, 0.0), strict=True):
        v_eq = muscle_geometry(0.0, rp.plant.joint, muscle)[3]
        v0 = muscle_geometry(theta0, rp.plant.joint, muscle)[3]
        gauge.append((atm_bar + p_eq) * v_eq / v0 - atm_bar)
    return pl.initial_state(rp.plant, theta0, gauge[0], gauge[1])


@dataclass(frozen=True)
class SimPoint:
    """What a study keeps of one simulation: per-period energy (SPEC §10), tracking, p_s."""

    periods: float
    per_period: dict[str, dict[str, float]]  # quantity -> {muscle1, muscle2, total}
    rms_error_deg: float
    max_error_deg: float
    ps_mean_nm: float
    clamped_fraction: float  # share of accounted samples with a desired pressure at the clamp
    records: np.ndarray | None = field(default=None, repr=False)  # (samples, len(COLUMNS))

    def total(self, quantity: str) -> float:
        return self.per_period[quantity]["total"]

    def column(self, name: str) -> np.ndarray:
        if self.records is None:
            raise ValueError("this simulation was run without keep_records")
        return self.records[:, COLUMNS.index(name)]


def _initial_state(task: SimTask) -> np.ndarray | None:
    return displaced_closed_state(task.config) if task.displaced_closed_start else None


def _point(task: SimTask, result: SimulationResult) -> SimPoint:
    table = result.energy.table(per_period=True)
    per_period = {q: {k: float(v) for k, v in row.items()} for q, row in table.items()}
    return SimPoint(
        periods=float(result.energy.periods), per_period=per_period,
        rms_error_deg=float(result.rms_error_deg), max_error_deg=float(result.max_error_deg),
        ps_mean_nm=float(result.ps_mean_nm), clamped_fraction=clamped_fraction(result.records, task.config),
        records=result.records if task.keep_records else None,
    )


def run_simulation(task: SimTask) -> SimPoint:
    """Module-level so that process pools and Dask workers import it by reference."""
    return _point(task, simulate(task.config, initial_state=_initial_state(task)))


def run_simulations(tasks: Sequence[SimTask]) -> list[SimPoint]:
    """[run_simulation(task) for task in tasks], in lockstep lanes where they share a grid."""
    results = simulate_many([t.config for t in tasks], [_initial_state(t) for t in tasks])
    return [_point(task, result) for task, result in zip(tasks, results, strict=True)]


# What the studies hand to map_tasks: chunks in multiples of the lanes, each run at once.
SIMULATIONS = Batched(run_simulation, run_simulations, LANES)


def load_kernels() -> None:
    """Run a 0.1 s simulation alone and in lockstep lanes, so that this process holds the
    simulator's compiled kernels: worker processes forked afterwards start with them instead of
    loading them again."""
    task = SimTask(load_config(None, ["run.duration_s=0.1", "energy.start_s=0"]))
    run_simulation(task)
    run_simulations([task] * LANES)


def idle_intervals_s(t_s: np.ndarray, any_open: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) of every stretch with no valve open, end = the first sample with one open."""
    closed = ~any_open.astype(bool)
    edges = np.diff(np.concatenate(([0], closed.astype(np.int8), [0])))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    dt = float(t_s[1] - t_s[0]) if t_s.size > 1 else 0.0
    return [(float(t_s[a]), float(t_s[b - 1]) + dt) for a, b in zip(starts, ends, strict=True)]


def muscle_valves_open(records: np.ndarray, muscle: int) -> np.ndarray:
    inlets, exhausts = valve_counts_of(records[:, SIGNAL_COLUMNS], muscle)
    return inlets + exhausts > 0


def longest_idle_s(records: np.ndarray, muscle: int, t_from_s: float, count: int = 3) -> list[tuple[float, float]]:
    """The `count` longest stretches from t_from_s on in which the muscle has no valve open
    (the natural dynamics alone shape its pressure: Figures 4.3, 4.7, 4.20)."""
    t = records[:, COLUMNS.index("t_s")]
    keep = t >= t_from_s
    stretches = idle_intervals_s(t[keep], muscle_valves_open(records[keep], muscle))
    return sorted(stretches, key=lambda iv: iv[0] - iv[1])[:count]


def clamped_fraction(records: np.ndarray, cfg: ExperimentConfig) -> float:
    """How often the delta-p unit asked for the 4 bar abs limit (SPEC §7) in the accounting window.

    Above it the stiffness the p_s asks for cannot be set, so energy figures stop meaning
    "how well p_s fits the natural dynamics".
    """
    t = records[:, COLUMNS.index("t_s")]
    window = records[t >= cfg.energy.start_s]
    if window.size == 0:
        return 0.0
    limit = cfg.controller.pressure_max_bar - 1e-9
    hit = (window[:, COLUMNS.index("p1_des_bar")] >= limit) | (window[:, COLUMNS.index("p2_des_bar")] >= limit)
    return float(np.mean(hit))
