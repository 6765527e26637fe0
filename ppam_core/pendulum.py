"""Pendulum inertia and gravity moment (§3.4.1, Table 3.1, Appendix A); SPEC §1 and §4."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ppam_core.config import DeviationConfig, PendulumConfig

G_M_S2 = 9.81


@dataclass(frozen=True)
class PendulumModel:
    inertia_kgm2: float  # D
    gravity_moment_nm: float  # M_g, signed: negative for the inverted pendulum
    friction_nms: float


def mounted_mass_kg(cfg: PendulumConfig) -> float:
    """m1 from the Model tab: the mounted discs plus the other masses."""
    return sum(d.mass_kg for d in cfg.discs if d.mounted) + cfg.other_masses_kg


def pendulum_model(cfg: PendulumConfig, m1_kg: float | None = None) -> PendulumModel:
    m1 = cfg.m1_kg if m1_kg is None else m1_kg
    inertia = m1 * cfg.l1_m**2 + cfg.m2_kg * (cfg.alpha * cfg.l2_m) ** 2 + cfg.i2_kgm2
    moment = G_M_S2 * (m1 * cfg.l1_m + cfg.m2_kg * cfg.alpha * cfg.l2_m)
    return PendulumModel(inertia, -moment if cfg.inverted else moment, cfg.friction_nms)


def estimated_model(cfg: PendulumConfig, dev: DeviationConfig) -> PendulumModel:
    """The controller's D-hat and M_g-hat: the deviations of §4.2.1.1 applied to the true model.

    `inertia` scales D, `mass` and `cog` scale the gravity moment (mass times CoG distance).
    """
    true = pendulum_model(cfg)
    return PendulumModel(
        true.inertia_kgm2 * (1.0 + dev.inertia),
        true.gravity_moment_nm * (1.0 + dev.mass) * (1.0 + dev.cog),
        true.friction_nms,
    )


def inertia_from_free_period_kgm2(period_s: float, gravity_moment_nm: float) -> float:
    """D estimated from the small-angle period with deflated muscles: D = M_g (T / 2 pi)^2."""
    return abs(gravity_moment_nm) * (period_s / (2.0 * math.pi)) ** 2
