"""Energy and valve action per period against a constant p_s (Figure 4.8, Table 4.3).

For every trajectory frequency the study runs one simulation per p_s of the grid and reports
the calculated p_s of (3.13) beside the p_s of least inlet exergy and of least valve action.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.params import calculated_ps_for
from ppam_core.studies.executor import ProgressFn, map_tasks
from ppam_core.studies.grids import DEFAULT_FREQUENCIES_HZ, DEFAULT_PS_RANGE_NM
from ppam_core.studies.runs import SIMULATIONS, SimTask

# The valley floor: the grid p_s whose inlet exergy per period lies within this margin of the
# minimum. The bang-bang controller makes the curve jump by ~1 J between neighbouring grid
# points, so a single argmin says less than the floor's extent.
FLOOR_MARGIN_J = 1.0


@dataclass(frozen=True)
class SweepRow:
    """Per-period totals of both muscles at one constant p_s."""

    ps_nm: float
    air_in_mg: float
    air_out_mg: float
    exergy_in_j: float
    exergy_out_j: float
    valve_in_ms: float
    valve_out_ms: float
    valve_total_ms: float
    rms_error_deg: float
    pressure_clamped_fraction: float  # share of samples where the desired pressure hit 4 bar abs


@dataclass(frozen=True)
class FrequencySweep:
    frequency_hz: float
    ps_calculated_nm: float
    ps_optimal_exergy_nm: float
    ps_optimal_valve_nm: float
    ps_floor_nm: tuple[float, float]  # lowest and highest p_s with exergy within FLOOR_MARGIN_J of the minimum
    rows: list[SweepRow]


@dataclass(frozen=True)
class SweepResult:
    frequencies: list[FrequencySweep]
    pressure_max_bar: float  # the desired-pressure clamp the sweep ran with (gauge)

    def to_json(self) -> dict[str, Any]:
        return {"frequencies": [asdict(f) for f in self.frequencies], "pressure_max_bar": self.pressure_max_bar,
                "floor_margin_j": FLOOR_MARGIN_J}


def ps_grid_nm(start_nm: float, stop_nm: float, step_nm: float) -> list[float]:
    """START:STOP:STEP with STOP included (6:52:1 is 47 values), rounded against float drift."""
    if step_nm <= 0.0:
        raise ValueError(f"p_s step must be positive, got {step_nm:g}")
    if stop_nm < start_nm:
        raise ValueError(f"p_s range stop ({stop_nm:g}) is below its start ({start_nm:g})")
    count = int(math.floor((stop_nm - start_nm) / step_nm + 1e-9)) + 1
    return [float(round(start_nm + i * step_nm, 9)) for i in range(count)]


def sweep_config(base: ExperimentConfig, frequency_hz: float, ps_nm: float) -> ExperimentConfig:
    """A sine at `frequency_hz` with a constant p_s; everything else as in `base`."""
    return with_updates(base, {
        "trajectory": {"kind": "sine", "frequency_hz": frequency_hz},
        "controller": {"ps_mode": "constant", "ps_nm": ps_nm},
    })


def argmin_ps(rows: Sequence[SweepRow], key: str) -> float:
    """The grid p_s of the least `key`; ties go to the lower p_s (less mean pressure)."""
    best = min(rows, key=lambda r: (getattr(r, key), r.ps_nm))
    return best.ps_nm


def valley_floor_nm(rows: Sequence[SweepRow], margin_j: float = FLOOR_MARGIN_J) -> tuple[float, float]:
    """(lowest, highest) grid p_s whose exergy is within `margin_j` of the minimum."""
    limit = min(r.exergy_in_j for r in rows) + margin_j
    floor = [r.ps_nm for r in rows if r.exergy_in_j <= limit]
    return min(floor), max(floor)


def run_sweep(
    base: ExperimentConfig,
    frequencies_hz: Sequence[float] = DEFAULT_FREQUENCIES_HZ,
    ps_values_nm: Sequence[float] | None = None,
    executor: Any = None,
    progress: ProgressFn | None = None,
    chunk_size: int | None = None,
) -> SweepResult:
    """`chunk_size`: simulations per task (default: guided, for throughput); a sweep that can be
    cancelled between progress reports wants 1, so that little runs on after a cancel."""
    ps_values = list(ps_values_nm) if ps_values_nm is not None else ps_grid_nm(*DEFAULT_PS_RANGE_NM)
    tasks = [SimTask(sweep_config(base, f, ps)) for f in frequencies_hz for ps in ps_values]
    points = map_tasks(executor, SIMULATIONS, tasks, progress, chunk_size=chunk_size)
    sweeps = []
    for i, f in enumerate(frequencies_hz):
        rows = []
        for j, ps in enumerate(ps_values):
            pt = points[i * len(ps_values) + j]
            rows.append(SweepRow(
                ps_nm=ps, air_in_mg=pt.total("air_in_mg"), air_out_mg=pt.total("air_out_mg"),
                exergy_in_j=pt.total("exergy_in_j"), exergy_out_j=pt.total("exergy_out_j"),
                valve_in_ms=pt.total("valve_in_ms"), valve_out_ms=pt.total("valve_out_ms"),
                valve_total_ms=pt.total("valve_in_ms") + pt.total("valve_out_ms"),
                rms_error_deg=pt.rms_error_deg, pressure_clamped_fraction=pt.clamped_fraction,
            ))
        sweeps.append(FrequencySweep(
            frequency_hz=float(f),
            ps_calculated_nm=calculated_ps_for(sweep_config(base, f, ps_values[0])),
            ps_optimal_exergy_nm=argmin_ps(rows, "exergy_in_j"),
            ps_optimal_valve_nm=argmin_ps(rows, "valve_total_ms"),
            ps_floor_nm=valley_floor_nm(rows),
            rows=rows,
        ))
    return SweepResult(sweeps, base.controller.pressure_max_bar)
