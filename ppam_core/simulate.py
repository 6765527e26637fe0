"""Offline simulation: the controller and the plant in one compiled loop, as fast as possible."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ppam_core import plant as pl
from ppam_core.config import ExperimentConfig
from ppam_core.controller import (
    OUT_SIZE,
    STATE_SIZE,
    ControllerParams,
    controller_step,
    holding_pressures_bar,
)
from ppam_core.energy import EnergySummary, summarise
from ppam_core.jit import kernel, long_kernel
from ppam_core.joint import muscle_geometry
from ppam_core.muscle import USABLE_CONTRACTION_PCT
from ppam_core.params import ResolvedParams, resolve
from ppam_core.plant import PlantParams, joint_torque_nm
from ppam_core.records import COL, COLUMNS, SIGNAL_COLUMNS, fill_record
from ppam_core.sensors import measured_pressures_bar
from ppam_core.signals import N_SIGNALS
from ppam_core.trajectory import periods_between


@kernel()
def quantise_angle(theta: float, counts_per_rev: int) -> float:
    step = 2.0 * math.pi / counts_per_rev
    return math.floor(theta / step + 0.5) * step


@kernel(inline="always")
def store_accumulators(y, acc_row, drawn_row) -> None:
    for j in range(8):
        acc_row[j] = y[pl.AIR_IN1 + j]
    drawn_row[0] = y[pl.AIR_DRAWN1]
    drawn_row[1] = y[pl.AIR_DRAWN2]


@kernel(inline="always")
def control_sample(
    pp: PlantParams, cp: ControllerParams, cs, y, k: int, counts_per_rev: int, quantise: bool, rec_row, acc_row,
    drawn_row, out, signals,
) -> None:
    """Sample k of the sample-and-hold loop (§3.4.4): the controller reads the plant state y
    (through the sensors' model when `quantise`, i.e. sensors.ideal = false) and writes the
    valve signals; the sample is recorded with the true state."""
    atm_bar = pp.pneu.atm_pa * 1e-5
    t = k * cp.sample_time_s
    theta = y[pl.THETA]
    measured = quantise_angle(theta, counts_per_rev) if quantise else theta
    p1 = y[pl.P1] * 1e-5
    p2 = y[pl.P2] * 1e-5
    p1_read, p2_read = p1, p2
    if quantise and pp.sensors.active:
        p1_read, p2_read = measured_pressures_bar(pp.sensors, k, p1, p2)
    controller_step(cp, cs, t, measured, y[pl.OMEGA], p1_read, p2_read, out, signals)
    _, t1, _, _, _ = muscle_geometry(theta, pp.joint, 1)
    _, t2, _, _, _ = muscle_geometry(theta, pp.joint, 2)
    fill_record(rec_row, t, theta, y[pl.OMEGA], p1 - atm_bar, p2 - atm_bar,
                joint_torque_nm(p1 - atm_bar, p2 - atm_bar, t1, t2), out, signals)
    store_accumulators(y, acc_row, drawn_row)


@long_kernel()
def simulate_kernel(
    pp: PlantParams, cp: ControllerParams, y, n_samples: int, substeps: int, delay_steps: int,
    step_s: float, counts_per_rev: int, quantise: bool, rec, acc, drawn,
) -> None:
    """Sample-and-hold loop (§3.4.4). rec: (n_samples, len(COLUMNS)); acc, drawn: accumulators
    and air drawn in per sample."""
    cs = np.zeros(STATE_SIZE)
    out = np.zeros(OUT_SIZE)
    signals = np.zeros(N_SIGNALS, dtype=np.int64)
    active = np.zeros(N_SIGNALS, dtype=np.int64)
    for k in range(n_samples):
        control_sample(pp, cp, cs, y, k, counts_per_rev, quantise, rec[k], acc[k], drawn[k], out, signals)
        pl.advance(y, active, signals, delay_steps, substeps, step_s, pp)
    store_accumulators(y, acc[n_samples], drawn[n_samples])


@dataclass(frozen=True)
class SimulationResult:
    config: ExperimentConfig
    records: np.ndarray  # (samples, len(COLUMNS))
    accumulators: np.ndarray  # (samples + 1, 8) air kg and exergy J at each sample's start
    air_drawn_kg: np.ndarray  # (samples + 1, 2) air drawn in through the exhausts, per muscle
    energy: EnergySummary
    rms_error_deg: float
    max_error_deg: float
    ps_mean_nm: float

    def column(self, name: str) -> np.ndarray:
        return self.records[:, COL[name]]

    def warnings(self) -> list[str]:
        theta = self.column("theta_rad")
        return extrapolation_warnings(self.config, float(theta.min()), float(theta.max()))

    def summary(self) -> dict:
        return {**summary_document(self.energy, self.rms_error_deg, self.max_error_deg, self.ps_mean_nm),
                "warnings": self.warnings()}


def summary_document(energy: EnergySummary, rms_error_deg: float, max_error_deg: float, ps_mean_nm: float) -> dict:
    """The run summary's figures in the keys of `ppam simulate --json` (DESIGN.md): one builder for
    the offline simulator, the rig service and stored runs."""
    return {"energy": energy.as_dict(), "tracking": {"rms_error_deg": rms_error_deg, "max_error_deg": max_error_deg},
            "ps": {"mean_nm": ps_mean_nm}}


def reaches_energy_window(cfg: ExperimentConfig, records: np.ndarray) -> bool:
    """Whether any sample lies in the accounting window t >= energy.start_s (else no energy figures)."""
    return records.shape[0] > 0 and records[-1, COL["t_s"]] >= cfg.energy.start_s - 1e-12


def recorded_summary(cfg: ExperimentConfig, records: np.ndarray, accumulators: np.ndarray) -> dict | None:
    """The summary of recorded samples (a rig run, whole or cut short); None before the window."""
    if not reaches_energy_window(cfg, records):
        return None
    return summary_document(*evaluate(cfg, records, accumulators, cfg.controller.sample_time_s))


def extrapolation_warnings(cfg: ExperimentConfig, theta_min_rad: float, theta_max_rad: float) -> list[str]:
    """The force and volume fits hold for 5-35 % contraction (SPEC §2); say when a run left that."""
    from ppam_core.params import joint_params

    jp = joint_params(cfg)
    lo, hi = USABLE_CONTRACTION_PCT
    out = []
    for muscle in (1, 2):
        eps = [muscle_geometry(th, jp, muscle)[0] for th in (theta_min_rad, theta_max_rad)]
        if min(eps) < lo or max(eps) > hi:
            out.append(
                f"muscle {muscle} contraction reached {min(eps):.1f}-{max(eps):.1f} %: outside the "
                f"{lo:g}-{hi:g} % range of the force and volume fits, the model is extrapolating"
            )
    return out


def initial_plant_state(cfg: ExperimentConfig, rp: ResolvedParams) -> np.ndarray:
    """At rest at the trajectory's start, pressures at the delta-p values holding it (SPEC §6)."""
    tp = rp.controller.trajectory
    theta0 = tp.initial_rad if tp.approach_s > 0.0 else tp.offset_rad + tp.amplitude_rad
    p1, p2 = holding_pressures_bar(rp.controller, theta0)
    return pl.initial_state(rp.plant, theta0, p1, p2)


def evaluate(
    cfg: ExperimentConfig, records: np.ndarray, accumulators: np.ndarray, sample_time_s: float,
    air_drawn_kg: np.ndarray | None = None,
) -> tuple[EnergySummary, float, float, float]:
    """Energy, tracking and p_s figures over the accounting window t >= energy.start_s
    (`air_drawn_kg` like `accumulators`, when known)."""
    t = records[:, COL["t_s"]]
    start = int(np.searchsorted(t, cfg.energy.start_s - 1e-12))
    end_t = t[-1] + sample_time_s
    from ppam_core.params import trajectory_params  # params imports this module

    periods = periods_between(trajectory_params(cfg), t[start], end_t)
    increments = accumulators[-1] - accumulators[start]
    drawn = None if air_drawn_kg is None else air_drawn_kg[-1] - air_drawn_kg[start]
    energy = summarise(periods, increments, records[start:, SIGNAL_COLUMNS], sample_time_s, drawn)
    err = np.degrees(records[start:, COL["theta_des_rad"]] - records[start:, COL["theta_rad"]])
    rms = float(np.sqrt(np.mean(err**2))) if err.size else 0.0
    mx = float(np.max(np.abs(err))) if err.size else 0.0
    ps_mean = float(np.mean(records[start:, COL["ps_nm"]])) if err.size else 0.0
    return energy, rms, mx, ps_mean


def prepared_run(
    cfg: ExperimentConfig, initial_state: np.ndarray | None = None, plant: PlantParams | None = None
) -> tuple[ResolvedParams, int, np.ndarray]:
    """(resolved parameters, samples, initial plant state) of a simulation: `simulate`'s arguments."""
    rp = resolve(cfg)
    if plant is not None:
        rp = ResolvedParams(plant, rp.controller, rp.step_s, rp.substeps, rp.delay_steps)
    n = int(round(cfg.run.duration_s / cfg.controller.sample_time_s))
    y = initial_plant_state(cfg, rp) if initial_state is None else np.array(initial_state, dtype=np.float64)
    return rp, n, y


def simulation_result(cfg: ExperimentConfig, rec: np.ndarray, acc: np.ndarray, drawn: np.ndarray) -> SimulationResult:
    energy, rms, mx, ps_mean = evaluate(cfg, rec, acc, cfg.controller.sample_time_s, drawn)
    return SimulationResult(cfg, rec, acc, drawn, energy, rms, mx, ps_mean)


def simulate(
    cfg: ExperimentConfig, initial_state: np.ndarray | None = None, plant: PlantParams | None = None
) -> SimulationResult:
    """`initial_state` (plant state vector) replaces the default start of SPEC §6 when given,
    e.g. closed muscles displaced from their equilibrium (Figure 4.4). `plant` replaces the
    configured plant (a hidden truth): the controller keeps the configured model."""
    return simulate_prepared(cfg, *prepared_run(cfg, initial_state, plant))


def simulate_prepared(cfg: ExperimentConfig, rp: ResolvedParams, n_samples: int, y: np.ndarray) -> SimulationResult:
    """`simulate` of what `prepared_run` returned."""
    rec = np.zeros((n_samples, len(COLUMNS)))
    acc = np.zeros((n_samples + 1, 8))
    drawn = np.zeros((n_samples + 1, 2))
    simulate_kernel(
        rp.plant, rp.controller, y, n_samples, rp.substeps, rp.delay_steps, rp.step_s,
        cfg.sensors.encoder_counts_per_rev, not cfg.sensors.ideal, rec, acc, drawn,
    )
    return simulation_result(cfg, rec, acc, drawn)
