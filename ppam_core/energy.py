"""Control effort and energy per muscle, accumulated and per period (§3.5, eqs 3.23-3.25)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ppam_core.signals import valve_counts_of

QUANTITIES = ("air_in_mg", "air_out_mg", "exergy_in_j", "exergy_out_j", "valve_in_ms", "valve_out_ms")


@dataclass(frozen=True)
class MuscleTotals:
    """Accumulated over the accounting window: kg, J and valve-open seconds (counting each valve)."""

    air_in_kg: float
    air_out_kg: float
    exergy_in_j: float
    exergy_out_j: float
    valve_in_s: float
    valve_out_s: float

    def as_report_units(self) -> dict[str, float]:
        return {
            "air_in_mg": self.air_in_kg * 1e6, "air_out_mg": self.air_out_kg * 1e6,
            "exergy_in_j": self.exergy_in_j, "exergy_out_j": self.exergy_out_j,
            "valve_in_ms": self.valve_in_s * 1e3, "valve_out_ms": self.valve_out_s * 1e3,
        }


# Air drawn in from the atmosphere through an open exhaust (SPEC §5): reported on its own, in
# neither air in nor air out, with no exergy. Known where the plant is simulated.
AIR_DRAWN = "air_drawn_mg"


@dataclass(frozen=True)
class EnergySummary:
    periods: float
    muscle1: MuscleTotals
    muscle2: MuscleTotals
    air_drawn_kg: tuple[float, float] | None = None  # (muscle 1, muscle 2), None when not known

    def table(self, per_period: bool) -> dict[str, dict[str, float]]:
        scale = 1.0 / self.periods if per_period and self.periods > 0 else 1.0
        m1, m2 = self.muscle1.as_report_units(), self.muscle2.as_report_units()
        out = {
            q: {"muscle1": m1[q] * scale, "muscle2": m2[q] * scale, "total": (m1[q] + m2[q]) * scale}
            for q in QUANTITIES
        }
        if self.air_drawn_kg is not None:
            d1, d2 = (x * 1e6 * scale for x in self.air_drawn_kg)
            out[AIR_DRAWN] = {"muscle1": d1, "muscle2": d2, "total": d1 + d2}
        return out

    def as_dict(self) -> dict:
        return {"periods": self.periods, "per_period": self.table(True), "accumulated": self.table(False)}


def valve_open_seconds(signals: np.ndarray, sample_time_s: float) -> tuple[float, float, float, float]:
    """(3.23) numerator: open-valve time of (inlets 1, exhausts 1, inlets 2, exhausts 2).

    `signals` is (samples, 8); an exhaust signal drives a pair of valves, so it counts twice.
    """
    s = signals.astype(np.float64)
    (in1, ex1), (in2, ex2) = valve_counts_of(s, 1), valve_counts_of(s, 2)
    return (float(in1.sum() * sample_time_s), float(ex1.sum() * sample_time_s),
            float(in2.sum() * sample_time_s), float(ex2.sum() * sample_time_s))


def summarise(
    periods: float, air_and_exergy: np.ndarray, signals: np.ndarray, sample_time_s: float,
    air_drawn_kg: np.ndarray | None = None,
) -> EnergySummary:
    """`air_and_exergy` = increments (air_in1, air_ex1, air_in2, air_ex2, x_in1, x_ex1, x_in2, x_ex2);
    `air_drawn_kg` = increments (muscle 1, muscle 2) of the air drawn in, when known."""
    a = air_and_exergy
    vi1, vo1, vi2, vo2 = valve_open_seconds(signals, sample_time_s)
    drawn = None if air_drawn_kg is None else (float(air_drawn_kg[0]), float(air_drawn_kg[1]))
    return EnergySummary(
        periods,
        MuscleTotals(float(a[0]), float(a[1]), float(a[4]), float(a[5]), vi1, vo1),
        MuscleTotals(float(a[2]), float(a[3]), float(a[6]), float(a[7]), vi2, vo2),
        drawn,
    )
