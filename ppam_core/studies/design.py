"""The joint's design characteristics (§2.2.2.3, Figures 2.7-2.9), from the joint and muscle model.

Figure 2.7: muscle 1's contraction against the joint angle for several leverage arms d_i and
leverage angles alpha_i, with the usable limits 5 % and 35 %. Figure 2.8: the static torque
(one muscle at 3 bar, the other vented: what each can lift) and the closed-muscle torque (both
at 3 bar gauge, closed at 0 deg, polytropic with n, then moved) for several d_i. Figure 2.9:
the same at the chosen design values (d = 30 mm, alpha = 60 deg, eps_c = 19 %) for 1, 2 and
3 bar, beside the pendulum's gravity torque. No simulation: the curves are (2.4)-(2.16).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.joint import closed_muscle_pressure_bar, muscle_geometry
from ppam_core.muscle import USABLE_CONTRACTION_PCT
from ppam_core.params import joint_params
from ppam_core.pendulum import pendulum_model

ANGLES_DEG = tuple(float(a) for a in np.arange(-40.0, 40.01, 0.5))
D_MM = (20.0, 25.0, 30.0, 35.0, 40.0)
ALPHA_DEG = (40.0, 50.0, 60.0, 70.0, 80.0)
DESIGN_PRESSURE_BAR = 3.0
PRESSURES_BAR = (1.0, 2.0, 3.0)
LINEAR_RANGE_DEG = 20.0  # "an almost linear evolution of the torque between -20 and 20 degrees"
THESIS_RANGE_DEG = 35.0  # "between the limits of 5% and 35% for an angle range between -35 and 35 degrees"


@dataclass(frozen=True)
class Curve:
    label: str
    values: list[float]  # over ANGLES_DEG


@dataclass(frozen=True)
class ContractionRange:
    label: str
    min_pct: float  # over +-THESIS_RANGE_DEG
    max_pct: float
    usable_from_deg: float  # the angle range in which 5 % <= eps1 <= 35 %
    usable_to_deg: float


@dataclass(frozen=True)
class ClosedLinearity:
    pressure_bar: float
    stiffness_nm_rad: float  # slope of the least-squares line over +-LINEAR_RANGE_DEG
    worst_deviation_pct: float  # largest distance from that line, % of the torque at 20 deg


@dataclass(frozen=True)
class DesignResult:
    angles_deg: tuple[float, ...]
    contraction_d: list[Curve]
    contraction_alpha: list[Curve]
    ranges: list[ContractionRange]
    static_d: list[Curve]  # muscle 1 alone at 3 bar: p t1(theta)
    closed_d: list[Curve]
    static_design: list[Curve]  # per pressure, muscle 1 and muscle 2 alone
    closed_design: list[Curve]
    gravity: Curve
    linearity: list[ClosedLinearity]
    max_gravity_nm: float
    lift_limit_deg: float  # within +-this, the muscle that must pull (the more contracted) lifts the mass at 3 bar
    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _variant(base: ExperimentConfig, d_mm: float | None = None, alpha_deg: float | None = None) -> ExperimentConfig:
    joint: dict[str, float] = {}
    if d_mm is not None:
        joint["d_mm"] = d_mm
    if alpha_deg is not None:
        joint["alpha_deg"] = alpha_deg
    return with_updates(base, {"model": {"joint": joint}})


def contraction_pct(cfg: ExperimentConfig, angles_deg: Sequence[float], muscle: int = 1) -> np.ndarray:
    jp = joint_params(cfg)
    return np.array([muscle_geometry(math.radians(a), jp, muscle)[0] for a in angles_deg])


def static_torque_nm(cfg: ExperimentConfig, angles_deg: Sequence[float], pressure_bar: float, muscle: int) -> np.ndarray:
    """|p t_i(theta)|: the torque one muscle gives alone at `pressure_bar` (the other vented)."""
    jp = joint_params(cfg)
    return np.array([pressure_bar * muscle_geometry(math.radians(a), jp, muscle)[1] for a in angles_deg])


def closed_torque_nm(cfg: ExperimentConfig, angles_deg: Sequence[float], pressure_bar: float) -> np.ndarray:
    """T(theta) = p1 t1 - p2 t2 with both muscles at `pressure_bar` closed at 0 deg (2.13)."""
    jp = joint_params(cfg)
    n, atm = cfg.model.pneumatics.polytropic_n, cfg.model.pneumatics.atm_bar_abs
    v10, v20 = muscle_geometry(0.0, jp, 1)[3], muscle_geometry(0.0, jp, 2)[3]
    out = []
    for a in angles_deg:
        _, t1, _, v1, _ = muscle_geometry(math.radians(a), jp, 1)
        _, t2, _, v2, _ = muscle_geometry(math.radians(a), jp, 2)
        p1 = closed_muscle_pressure_bar(pressure_bar, v10, v1, n, atm)
        p2 = closed_muscle_pressure_bar(pressure_bar, v20, v2, n, atm)
        out.append(p1 * t1 - p2 * t2)
    return np.array(out)


def _usable(angles: np.ndarray, eps: np.ndarray) -> tuple[float, float]:
    lo, hi = USABLE_CONTRACTION_PCT
    ok = (eps >= lo) & (eps <= hi)
    centre = int(np.argmin(np.abs(angles)))
    if not ok[centre]:
        return math.nan, math.nan
    i = j = centre
    while i > 0 and ok[i - 1]:
        i -= 1
    while j < len(ok) - 1 and ok[j + 1]:
        j += 1
    return float(angles[i]), float(angles[j])


def _range(label: str, angles: np.ndarray, eps: np.ndarray) -> ContractionRange:
    inside = np.abs(angles) <= THESIS_RANGE_DEG + 1e-9
    lo, hi = _usable(angles, eps)
    return ContractionRange(label, float(eps[inside].min()), float(eps[inside].max()), lo, hi)


def _linearity(angles: np.ndarray, torque: np.ndarray, pressure_bar: float) -> ClosedLinearity:
    inside = np.abs(angles) <= LINEAR_RANGE_DEG + 1e-9
    x, y = np.radians(angles[inside]), torque[inside]
    slope, offset = np.polyfit(x, y, 1)
    worst = float(np.max(np.abs(y - (slope * x + offset))))
    return ClosedLinearity(pressure_bar, float(slope), worst / float(np.max(np.abs(y))) * 100.0)


def run_design(base: ExperimentConfig, angles_deg: Sequence[float] = ANGLES_DEG) -> DesignResult:
    angles = np.array(angles_deg)
    contraction_d, contraction_alpha, ranges, static_d, closed_d = [], [], [], [], []
    for d in D_MM:
        cfg = _variant(base, d_mm=d)
        eps = contraction_pct(cfg, angles)
        contraction_d.append(Curve(f"d = {d:g} mm", eps.tolist()))
        ranges.append(_range(f"d = {d:g} mm, α = {base.model.joint.alpha_deg:g}°", angles, eps))
        static_d.append(Curve(f"d = {d:g} mm", static_torque_nm(cfg, angles, DESIGN_PRESSURE_BAR, 1).tolist()))
        closed_d.append(Curve(f"d = {d:g} mm", closed_torque_nm(cfg, angles, DESIGN_PRESSURE_BAR).tolist()))
    for alpha in ALPHA_DEG:
        cfg = _variant(base, alpha_deg=alpha)
        eps = contraction_pct(cfg, angles)
        contraction_alpha.append(Curve(f"α = {alpha:g}°", eps.tolist()))
        ranges.append(_range(f"d = {base.model.joint.d_mm:g} mm, α = {alpha:g}°", angles, eps))
    static_design, closed_design, linearity = [], [], []
    for p in PRESSURES_BAR:
        for muscle in (1, 2):
            static_design.append(Curve(f"muscle {muscle}, {p:g} bar",
                                       static_torque_nm(base, angles, p, muscle).tolist()))
        closed = closed_torque_nm(base, angles, p)
        closed_design.append(Curve(f"{p:g} bar", closed.tolist()))
        linearity.append(_linearity(angles, closed, p))
    pm = pendulum_model(base.model.pendulum)
    gravity = pm.gravity_moment_nm * np.sin(np.radians(angles))
    inside = np.abs(angles) <= THESIS_RANGE_DEG + 1e-9
    # holding at theta < 0 takes T = p1 t1 > 0 (muscle 1, the contracted one), at theta > 0 muscle 2
    pulling = np.where(angles < 0.0, static_torque_nm(base, angles, DESIGN_PRESSURE_BAR, 1),
                       static_torque_nm(base, angles, DESIGN_PRESSURE_BAR, 2))
    short = np.abs(angles[pulling < np.abs(gravity)])
    lift_limit = float(short.min()) - (angles[1] - angles[0]) if short.size else float(np.abs(angles).max())
    return DesignResult(
        angles_deg=tuple(angles_deg), contraction_d=contraction_d, contraction_alpha=contraction_alpha,
        ranges=ranges, static_d=static_d, closed_d=closed_d, static_design=static_design,
        closed_design=closed_design, gravity=Curve("gravity torque M_g sin θ", gravity.tolist()),
        linearity=linearity, max_gravity_nm=float(np.max(np.abs(gravity[inside]))), lift_limit_deg=lift_limit,
    )
