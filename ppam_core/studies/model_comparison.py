"""Does the identified model pay off? Control of the truth rig with each model.

For each model (nominal, identified, truth) in the controller, the plant being the truth: the
calculated p_s of (3.13) for a 2 Hz sine, and that experiment's tracking error and exergy per
period. Beside them the truth rig's own sweep optimum (the constant p_s of least inlet exergy),
which is what the calculated p_s should hit (§4.2.2.2: the minimum lies near it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.params import calculated_ps_for, plant_params
from ppam_core.simulate import simulate
from ppam_core.studies.executor import ProgressFn
from ppam_core.studies.sweep import run_sweep

EXPERIMENT = {"trajectory": {"kind": "sine", "frequency_hz": 2.0}, "controller": {"ps_mode": "calculated"},
              "run": {"duration_s": 6.0}, "energy": {"start_s": 2.0}}


@dataclass(frozen=True)
class ModelRow:
    model: str
    ps_calculated_nm: float
    rms_error_deg: float
    exergy_in_j: float  # per period, both muscles
    valve_total_ms: float


@dataclass(frozen=True)
class ModelComparison:
    rows: list[ModelRow]
    truth_sweep_optimum_nm: float  # constant p_s of least inlet exergy on the truth rig
    sweep_ps_nm: list[float]
    sweep_exergy_in_j: list[float]

    def to_json(self) -> dict[str, Any]:
        return {"rows": [asdict(r) for r in self.rows], "truth_sweep_optimum_nm": self.truth_sweep_optimum_nm,
                "sweep": {"ps_nm": self.sweep_ps_nm, "exergy_in_j": self.sweep_exergy_in_j}}


def compare_models(
    base: ExperimentConfig, models: dict[str, ExperimentConfig], truth: ExperimentConfig,
    ps_grid_nm: Sequence[float], executor: Any = None, progress: ProgressFn | None = None,
) -> ModelComparison:
    """`models`: name -> a config whose `model` the controller uses; `truth`: the plant's."""
    truth_plant = plant_params(with_updates(truth, EXPERIMENT))
    rows = []
    for name, model_cfg in models.items():
        cfg = with_updates(base, {**EXPERIMENT, "model": model_cfg.model.model_dump()})
        result = simulate(cfg, plant=truth_plant)
        per = result.energy.table(per_period=True)
        rows.append(ModelRow(name, calculated_ps_for(cfg), result.rms_error_deg, float(per["exergy_in_j"]["total"]),
                             float(per["valve_in_ms"]["total"] + per["valve_out_ms"]["total"])))
    sweep = run_sweep(with_updates(truth, {"run": EXPERIMENT["run"], "energy": EXPERIMENT["energy"]}), [2.0],
                      list(ps_grid_nm), executor, progress).frequencies[0]
    return ModelComparison(rows, sweep.ps_optimal_exergy_nm, [r.ps_nm for r in sweep.rows],
                           [r.exergy_in_j for r in sweep.rows])
