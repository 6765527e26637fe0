"""Bang-bang pressure controller with dead zone and hysteresis (Figure 3.2, Tables 4.1 and 4.4)."""

from __future__ import annotations

from typing import NamedTuple

from ppam_core.config import BangBangConfig
from ppam_core.jit import kernel

TABLE_4_4_SWITCH_BAR_ABS = 2.5


class BangBangLevels(NamedTuple):
    """Levels a..f in bar for measured pressure below and at/above switch_bar_abs."""

    low: tuple[float, float, float, float, float, float]
    high: tuple[float, float, float, float, float, float]
    switch_bar_abs: float


def levels_from_config(cfg: BangBangConfig) -> BangBangLevels:
    if cfg.table == "4.1":
        lv = (-120.0, -60.0, -50.0, 50.0, 60.0, 120.0)
        lo = hi = lv
    elif cfg.table == "4.4":
        lo = (-120.0, -60.0, -40.0, 40.0, 60.0, 120.0)
        hi = (-120.0, -30.0, -25.0, 25.0, 30.0, 120.0)
    else:
        lo = hi = (cfg.a_mbar, cfg.b_mbar, cfg.c_mbar, cfg.d_mbar, cfg.e_mbar, cfg.f_mbar)
    to_bar = tuple(x * 1e-3 for x in lo), tuple(x * 1e-3 for x in hi)
    return BangBangLevels(to_bar[0], to_bar[1], TABLE_4_4_SWITCH_BAR_ABS)  # type: ignore[arg-type]


@kernel()
def bangbang_update(
    p_err_bar: float, p_meas_abs_bar: float, inlets: int, exhausts: int, lv: BangBangLevels
) -> tuple[int, int]:
    """New (inlets open 0/1/2, exhausts open 0/2/4) from p_err = p_desired - p_measured.

    Between the switching levels the previous valve state holds (hysteresis); since c < d an
    inlet and an exhaust are never open together.
    """
    a, b, c, d, e, f = lv.low if p_meas_abs_bar < lv.switch_bar_abs else lv.high
    if p_err_bar >= f:
        inlets = 2
    elif p_err_bar >= e:
        inlets = max(inlets, 1)
    elif p_err_bar < d:
        inlets = 0
    if p_err_bar <= a:
        exhausts = 4
    elif p_err_bar <= b:
        exhausts = max(exhausts, 2)
    elif p_err_bar > c:
        exhausts = 0
    return inlets, exhausts
