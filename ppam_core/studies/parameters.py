"""Single plausible changes of the model against the thesis's numbers (docs/results.md).

1. Against Tables 4.2 and 4.3 together: our calculated p_s is ~10 % above the thesis's (Table
   4.3) while Table 4.2's air and exergy agree; a change that closes the first gap must not
   open the second. Each change is one parameter, within what the thesis's own uncertainty
   allows (masses and CoG estimated, §2.2.3; geometry as drawn; volume fit and n not
   measured, L1536-1538).
2. Against L1306 (the chirp at a constant 21 Nm opens four exhausts above 1.92 Hz): which
   pneumatic change lets the pressure error reach Table 4.1's level a (-120 mbar)?
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.params import calculated_ps_for, resolve
from ppam_core.records import COLUMNS, SIGNAL_COLUMNS
from ppam_core.signals import valve_counts_of
from ppam_core.studies.chirp import (
    END_HZ,
    ENERGY_START_S,
    START_HZ,
    SWEEP_S,
    chirp_config,
    instantaneous_frequency_hz,
)
from ppam_core.studies.executor import ProgressFn, map_tasks
from ppam_core.studies.runs import SIMULATIONS, SimPoint, SimTask
from ppam_core.studies.table42 import FREQUENCY_HZ as TABLE_4_2_HZ
from ppam_core.studies.thesis import TABLE_4_2, TABLE_4_3
from ppam_core.valve_model import expected_pressure_slope_pa_s, muscle_volume_m3

# (label, partial config update): one change each
MODEL_CHANGES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("none (SPEC defaults)", {}),
    ("m1 4.8 kg (−10 %)", {"model": {"pendulum": {"m1_kg": 4.8}}}),
    ("m1 5.86 kg (+10 %)", {"model": {"pendulum": {"m1_kg": 5.86}}}),
    ("l1 0.38 m (−5 %)", {"model": {"pendulum": {"l1_m": 0.38}}}),
    ("link CoG α 0.70 (−9 %)", {"model": {"pendulum": {"alpha": 0.70}}}),
    ("link inertia i2 +50 %", {"model": {"pendulum": {"i2_kgm2": 0.0543}}}),
    ("leverage d 32 mm (+2 mm)", {"model": {"joint": {"d_mm": 32.0}}}),
    ("base offset b 42 mm (+2 mm)", {"model": {"joint": {"b_mm": 42.0}}}),
    ("leverage angle α 65° (+5°)", {"model": {"joint": {"alpha_deg": 65.0}}}),
    ("contraction at 0° 21 % (+2 %)", {"model": {"joint": {"eps_c_pct": 21.0}}}),
    ("muscle length l0 115 mm (+5 mm)", {"model": {"muscle": {"l0_mm": 115.0}}}),
    ("dead volume 10 ml", {"model": {"pneumatics": {"dead_volume_ml": 10.0}}}),
    ("polytropic n 1.2", {"model": {"pneumatics": {"polytropic_n": 1.2}}}),
    ("force function −10 %", {"model": {"muscle": {"force_scale": 0.9}}}),
    ("force function +10 %", {"model": {"muscle": {"force_scale": 1.1}}}),
    ("volume function +10 %", {"model": {"muscle": {"volume_scale": 1.1}}}),
)
TABLE_4_3_HZ = tuple(sorted(TABLE_4_3))

PNEUMATIC_CHANGES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("none (SPEC defaults)", {}),
    ("valve C 15 (−40 %)", {"model": {"pneumatics": {"valve_c": 15.0}}}),
    ("valve C 10 (−60 %)", {"model": {"pneumatics": {"valve_c": 10.0}}}),
    ("valve C 7 (−72 %)", {"model": {"pneumatics": {"valve_c": 7.0}}}),
    ("valve C 5 (−80 %)", {"model": {"pneumatics": {"valve_c": 5.0}}}),
    ("critical ratio b 0.5", {"model": {"pneumatics": {"valve_b": 0.5}}}),
    ("valve delay 1.5 ms", {"model": {"pneumatics": {"valve_delay_s": 0.0015}}}),
    ("valve delay 1.9 ms (below the 2 ms sample)", {"model": {"pneumatics": {"valve_delay_s": 0.0019}}}),
    ("dead volume 20 ml", {"model": {"pneumatics": {"dead_volume_ml": 20.0}}}),
    ("dead volume 50 ml", {"model": {"pneumatics": {"dead_volume_ml": 50.0}}}),
)


@dataclass(frozen=True)
class ModelChange:
    label: str
    ps_calculated_nm: dict[float, float]  # frequency -> ours
    ps_relative_to_thesis: dict[float, float]  # (ours - thesis) / thesis, Table 4.3 calculated
    table42_relative: dict[str, float]  # "air_in_mg@16" ... -> (ours - thesis) / thesis, totals

    @property
    def worst_ps(self) -> float:
        return max(abs(v) for v in self.ps_relative_to_thesis.values())


@dataclass(frozen=True)
class PneumaticChange:
    label: str
    four_exhausts_ms: float  # time with all four exhausts of a muscle open (either muscle), from 0.5 s
    two_inlets_ms: float  # likewise both inlets
    first_four_exhausts_hz: float | None  # instantaneous trajectory frequency when first seen
    worst_pressure_error_mbar: float  # most negative required - actual, either muscle
    valve_out_ms: float  # accumulated exhaust valve action
    rms_error_deg: float
    table42_relative: dict[str, float]  # the change's Table 4.2 totals against the thesis's


MODEL_QUANTITIES = ("air_in_mg", "exergy_in_j")
PNEUMATIC_QUANTITIES = ("air_in_mg", "valve_in_ms", "valve_out_ms")


@dataclass(frozen=True)
class ExhaustMargin:
    """Why our pressure error stays small: one exhaust pair vents faster than the chirp asks."""

    required_fall_bar_s: float  # the steepest fall of the required pressure (muscle 1, chirp at 21 Nm)
    one_pair_fall_bar_s: float  # the venting slope of one exhaust pair at that pressure and volume
    at_pressure_bar: float  # gauge


@dataclass(frozen=True)
class ParametersResult:
    model: list[ModelChange]
    pneumatic: list[PneumaticChange]
    margin: ExhaustMargin

    def to_json(self) -> dict[str, Any]:
        return {
            "model": [{**asdict(m), "ps_calculated_nm": {str(k): v for k, v in m.ps_calculated_nm.items()},
                       "ps_relative_to_thesis": {str(k): v for k, v in m.ps_relative_to_thesis.items()}}
                      for m in self.model],
            "pneumatic": [asdict(p) for p in self.pneumatic],
            "margin": asdict(self.margin),
        }


def _col(records: np.ndarray, name: str) -> np.ndarray:
    return records[:, COLUMNS.index(name)]


def _pneumatic_change(label: str, records: np.ndarray, per_period_out_ms: float, periods: float,
                      rms_deg: float, table42: dict[str, float]) -> PneumaticChange:
    t = _col(records, "t_s")
    ts = float(t[1] - t[0])
    counted = t >= ENERGY_START_S  # after the start transient, as the chirp study counts
    four = np.zeros(t.shape, dtype=bool)
    two_in = np.zeros(t.shape, dtype=bool)
    worst = 0.0
    for m in (1, 2):
        inlets, exhausts = valve_counts_of(records[:, SIGNAL_COLUMNS], m)
        four |= (exhausts == 4) & counted
        two_in |= (inlets == 2) & counted
        err = _col(records, f"p{m}_des_bar") - _col(records, f"p{m}_bar")
        worst = min(worst, float(err[counted].min()) * 1e3)
    hits = np.flatnonzero(four)
    first = (float(instantaneous_frequency_hz(t[hits[0]:hits[0] + 1], START_HZ, END_HZ, SWEEP_S)[0])
             if hits.size else None)
    return PneumaticChange(label, float(four.sum() * ts * 1e3), float(two_in.sum() * ts * 1e3), first,
                           worst, per_period_out_ms * periods, rms_deg, table42)


def exhaust_margin(base: ExperimentConfig, records: np.ndarray) -> ExhaustMargin:
    """The steepest required fall of muscle 1's pressure against one exhaust pair's venting slope."""
    t = _col(records, "t_s")
    p_des = _col(records, "p1_des_bar")
    slope = np.gradient(p_des, t)
    keep = t >= ENERGY_START_S
    k = int(np.flatnonzero(keep)[np.argmin(slope[keep])])
    rp = resolve(base)
    volume, dv = muscle_volume_m3(float(_col(records, "theta_rad")[k]), rp.plant.joint, 1)
    p_abs_pa = (float(_col(records, "p1_bar")[k]) + base.model.pneumatics.atm_bar_abs) * 1e5
    omega = float(_col(records, "omega_rad_s")[k])
    vent = expected_pressure_slope_pa_s(rp.plant, p_abs_pa, volume, dv * omega, 0.0, 2.0) * 1e-5
    return ExhaustMargin(float(slope[k]), float(vent), float(_col(records, "p1_bar")[k]))


def run_parameters(
    base: ExperimentConfig,
    model_changes: Sequence[tuple[str, dict[str, Any]]] = MODEL_CHANGES,
    pneumatic_changes: Sequence[tuple[str, dict[str, Any]]] = PNEUMATIC_CHANGES,
    executor: Any = None,
    progress: ProgressFn | None = None,
) -> ParametersResult:
    table_ps = sorted(TABLE_4_2)

    def table42_tasks(cfg: ExperimentConfig) -> list[SimTask]:
        return [SimTask(with_updates(cfg, {"trajectory": {"kind": "sine", "frequency_hz": TABLE_4_2_HZ},
                                           "controller": {"ps_mode": "constant", "ps_nm": ps}})) for ps in table_ps]

    def table42_relative(pts: Sequence[SimPoint], quantities: Sequence[str]) -> dict[str, float]:
        return {f"{q}@{ps:g}": (pt.total(q) - TABLE_4_2[ps][q]["total"]) / TABLE_4_2[ps][q]["total"]
                for ps, pt in zip(table_ps, pts, strict=True) for q in quantities}

    configs = [with_updates(base, upd) for _, upd in model_changes]
    pneu_configs = [with_updates(base, upd) for _, upd in pneumatic_changes]
    chirps = [chirp_config(c, "constant") for c in pneu_configs]
    tasks = [t for c in configs + pneu_configs for t in table42_tasks(c)]
    n42 = len(tasks)
    tasks += [SimTask(c, keep_records=True) for c in chirps]
    points = map_tasks(executor, SIMULATIONS, tasks, progress)
    per = len(table_ps)

    model = []
    for i, ((label, _), cfg) in enumerate(zip(model_changes, configs, strict=True)):
        ps_calc = {f: calculated_ps_for(with_updates(cfg, {"trajectory": {"kind": "sine", "frequency_hz": f}}))
                   for f in TABLE_4_3_HZ}
        model.append(ModelChange(label, ps_calc, {f: (ps_calc[f] - TABLE_4_3[f][0]) / TABLE_4_3[f][0]
                                                  for f in TABLE_4_3_HZ},
                                 table42_relative(points[i * per:(i + 1) * per], MODEL_QUANTITIES)))
    pneumatic = []
    for k, (label, _) in enumerate(pneumatic_changes):
        pt = points[n42 + k]
        j = (len(model_changes) + k) * per
        pneumatic.append(_pneumatic_change(label, _records(pt), pt.total("valve_out_ms"), pt.periods,
                                           pt.rms_error_deg, table42_relative(points[j:j + per], PNEUMATIC_QUANTITIES)))
    return ParametersResult(model, pneumatic, exhaust_margin(chirps[0], _records(points[n42])))


def _records(pt: SimPoint) -> np.ndarray:
    if pt.records is None:
        raise ValueError("a chirp run came back without its records")
    return pt.records
