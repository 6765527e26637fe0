"""One simulation as a unit of work for an executor: a task in, a small picklable result out."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ppam_core.config import ExperimentConfig
from ppam_core.simulate import COLUMNS, simulate


@dataclass(frozen=True)
class SimTask:
    config: ExperimentConfig
    keep_records: bool = False  # the whole time series; only the few runs that are plotted need it


@dataclass(frozen=True)
class SimPoint:
    """What a study keeps of one simulation: per-period energy (SPEC §10), tracking, p_s."""

    periods: float
    per_period: dict[str, dict[str, float]]  # quantity -> {muscle1, muscle2, total}
    rms_error_deg: float
    max_error_deg: float
    ps_mean_nm: float
    records: np.ndarray | None = field(default=None, repr=False)  # (samples, len(COLUMNS))

    def total(self, quantity: str) -> float:
        return self.per_period[quantity]["total"]

    def column(self, name: str) -> np.ndarray:
        if self.records is None:
            raise ValueError("this simulation was run without keep_records")
        return self.records[:, COLUMNS.index(name)]


def run_simulation(task: SimTask) -> SimPoint:
    """Module-level so that process pools and Dask workers import it by reference."""
    result = simulate(task.config)
    table = result.energy.table(per_period=True)
    per_period = {q: {k: float(v) for k, v in row.items()} for q, row in table.items()}
    return SimPoint(
        periods=float(result.energy.periods), per_period=per_period,
        rms_error_deg=float(result.rms_error_deg), max_error_deg=float(result.max_error_deg),
        ps_mean_nm=float(result.ps_mean_nm), records=result.records if task.keep_records else None,
    )
