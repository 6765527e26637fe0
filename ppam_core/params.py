"""From the experiment configuration to the compiled kernels' parameter tuples (SI, converted once)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ppam_core.bangbang import levels_from_config
from ppam_core.config import PLANT_STEP_S, ExperimentConfig
from ppam_core.controller import PS_CALCULATED, PS_MODES, ControllerParams
from ppam_core.iso6358 import std_l_min_bar_to_m3_s_pa, temperature_factor
from ppam_core.joint import JointParams, central_rod_length_m
from ppam_core.pendulum import estimated_model, pendulum_model
from ppam_core.plant import PlantParams
from ppam_core.pneumatics import T_ATM_K, PneumaticParams
from ppam_core.sensors import pressure_sensor_params
from ppam_core.stiffness import calculated_ps_nm
from ppam_core.trajectory import CHIRP, SINE, TrajectoryParams
from ppam_core.velocity_filter import PASS_THROUGH, lowpass_coefficients

CALCULATED_PS_POINTS = 200  # z of (3.13); SPEC §8 asks z >= 100


def joint_params(cfg: ExperimentConfig, force_error: float = 0.0) -> JointParams:
    """The joint of the plant; with `force_error` (deviation.force) the controller's model of it."""
    j, m = cfg.model.joint, cfg.model.muscle
    b, lb, d, alpha = j.b_mm * 1e-3, j.lb_mm * 1e-3, j.d_mm * 1e-3, math.radians(j.alpha_deg)
    lc = central_rod_length_m(b, lb, d, alpha)  # symmetric design: both rods equal at theta_c
    return JointParams(
        l0_m=m.l0_mm * 1e-3, b1_m=b, b2_m=b, lb_m=lb, d1_m=d, d2_m=d,
        sin_alpha1=math.sin(alpha), cos_alpha1=math.cos(alpha), sin_alpha2=math.sin(alpha),
        cos_alpha2=math.cos(alpha), eps_c_pct=j.eps_c_pct, length_c1_m=lc, length_c2_m=lc,
        force_scale=m.force_scale * (1.0 + force_error), dead_volume_m3=cfg.model.pneumatics.dead_volume_ml * 1e-6,
        volume_scale=m.volume_scale,
    )


def pneumatic_params(cfg: ExperimentConfig) -> PneumaticParams:
    pn = cfg.model.pneumatics
    supply_pa, atm_pa = pn.supply_bar_abs * 1e5, pn.atm_bar_abs * 1e5
    return PneumaticParams(
        n=pn.polytropic_n, valve_c_m3_s_pa=std_l_min_bar_to_m3_s_pa(pn.valve_c), valve_b=pn.valve_b,
        supply_pa=supply_pa, atm_pa=atm_pa, t_supply_k=T_ATM_K,
        # the kernel's Python original: calling the kernel here would load numba's compiler into
        # every process that only validates a configuration (~0.8 s of CPU in the web process)
        supply_temperature_factor=temperature_factor.py_func(T_ATM_K), log_supply_ratio=math.log(supply_pa / atm_pa),
    )


def plant_params(cfg: ExperimentConfig) -> PlantParams:
    pm = pendulum_model(cfg.model.pendulum)
    pn = cfg.model.pneumatics
    se = cfg.sensors
    return PlantParams(joint_params(cfg), pneumatic_params(cfg), pm.inertia_kgm2, pm.gravity_moment_nm, pm.friction_nms,
                       tuple(float(c) for c in pn.valve_c_scale), (pn.leak_c[0] / pn.valve_c, pn.leak_c[1] / pn.valve_c),
                       pn.exhaust_valves_per_muscle / 4.0,
                       0.0 if pn.exhaust_silencer_c is None else pn.valve_c / pn.exhaust_silencer_c,
                       pressure_sensor_params(se.pressure_noise_mbar, se.pressure_accuracy_mbar, se.adc_bits,
                                              se.noise_seed))


def trajectory_params(cfg: ExperimentConfig) -> TrajectoryParams:
    tr = cfg.trajectory
    return TrajectoryParams(
        kind=SINE if tr.kind == "sine" else CHIRP,
        amplitude_rad=math.radians(tr.amplitude_deg), offset_rad=math.radians(tr.offset_deg),
        f0_hz=tr.frequency_hz, f1_hz=tr.frequency_end_hz if tr.kind == "chirp" else tr.frequency_hz,
        sweep_s=tr.sweep_s, initial_rad=math.radians(tr.initial_angle_deg), approach_s=tr.approach_s,
        hold_s=tr.hold_s, release_s=math.inf if tr.release_s is None else tr.release_s,
    )


@dataclass(frozen=True)
class ResolvedParams:
    plant: PlantParams
    controller: ControllerParams
    step_s: float
    substeps: int
    delay_steps: int


def calculated_ps_for(cfg: ExperimentConfig) -> float:
    """The constant p_s of (3.13) for the configured trajectory (one period; a chirp's whole sweep)."""
    tp = trajectory_params(cfg)
    est = estimated_model(cfg.model.pendulum, cfg.deviation)
    span = tp.sweep_s if tp.kind == CHIRP else 1.0 / tp.f0_hz
    return float(calculated_ps_nm(
        joint_params(cfg, cfg.deviation.force), cfg.model.pneumatics.polytropic_n,
        cfg.model.pneumatics.atm_bar_abs, est.inertia_kgm2, est.gravity_moment_nm, tp,
        tp.approach_s + tp.hold_s, span, CALCULATED_PS_POINTS,
    ))


def controller_params(cfg: ExperimentConfig) -> ControllerParams:
    c = cfg.controller
    est = estimated_model(cfg.model.pendulum, cfg.deviation)
    mode = PS_MODES[c.ps_mode]
    ps = calculated_ps_for(cfg) if mode == PS_CALCULATED else c.ps_nm
    tp = trajectory_params(cfg)
    return ControllerParams(
        kp=c.kp, kd=c.kd, ki=c.ki, sample_time_s=c.sample_time_s, ps_mode=mode, ps_nm=ps,
        ps_min_nm=c.ps_min_nm, ps_max_nm=c.ps_max_nm, approach_ps_nm=cfg.trajectory.approach_ps_nm,
        p_max_bar=c.pressure_max_bar, ideal_velocity=cfg.sensors.ideal,
        velocity_filter=(lowpass_coefficients(c.velocity_cutoff_hz, c.sample_time_s) if c.velocity_filter
                         else PASS_THROUGH),
        levels=levels_from_config(c.bangbang), inertia_hat=est.inertia_kgm2,
        gravity_moment_hat=est.gravity_moment_nm, joint_hat=joint_params(cfg, cfg.deviation.force),
        n=cfg.model.pneumatics.polytropic_n, p_atm_bar=cfg.model.pneumatics.atm_bar_abs,
        release_s=tp.release_s, trajectory=tp, ps_online_scale=1.0 + cfg.deviation.ps,
        release_vent=cfg.trajectory.release_valves == "vented",
    )


def resolve(cfg: ExperimentConfig) -> ResolvedParams:
    substeps = int(round(cfg.controller.sample_time_s / PLANT_STEP_S))
    delay = int(round(cfg.model.pneumatics.valve_delay_s / PLANT_STEP_S))
    return ResolvedParams(plant_params(cfg), controller_params(cfg), PLANT_STEP_S, substeps, delay)
