"""`ppam study closed-loop --truth TRUTH.toml --out DIR`: the lab's closed loop on the simulated
rig with a hidden truth — measure, identify, predict, confirm (docs/series.md).

1. **Measure**: a grid series over p_s at each frequency on the truth rig, and a tune per
   frequency (server/control/rig_service.py's series, the same code as `ppam series`).
2. **Identify**: the identification procedures recorded on the truth rig and `ppam identify`'s
   fit (server/studies/identification_study.py).
3. **Predict**: the offline sweep of the identified model, beside the nominal model's and the
   calculated p_s of eq. 3.13.
4. **Confirm**: per frequency, the optimum p_s and its objective from each source, and whether
   the identified model predicts the rig's grid optimum within the grid step where the nominal
   model does not.

The simulated rig's plant advances one sample period per tick whatever the wall clock does, so
the study runs its series unpaced (as fast as the loop computes): the runs are the ones a paced
rig would make, tick for tick.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.params import calculated_ps_for
from ppam_core.studies.sweep import SweepResult, argmin_ps, ps_grid_nm, run_sweep, sweep_config
from ppam_core.truth import PlantTruth
from server.control.rt_loop import UnpacedClock

OBJECTIVE = "exergy_in_j"


@dataclass(frozen=True)
class FrequencyRow:
    frequency_hz: float
    calculated_nm: float  # eq. 3.13, nominal model
    offline_nominal_nm: float
    offline_nominal_j: float
    offline_identified_nm: float
    offline_identified_j: float
    rig_grid_nm: float
    rig_grid_j: float
    rig_tune_nm: float
    rig_tune_j: float
    rig_tune_runs: int
    identified_within_step: bool
    nominal_within_step: bool


@dataclass(frozen=True)
class ClosedLoopResult:
    ps_grid_nm: list[float]
    grid_series_id: int
    tune_series_id: int
    identification_runs: list[int]
    identified: dict[str, float]
    rows: list[FrequencyRow]
    identified_config: ExperimentConfig | None = None  # the model the identification gave (not in the JSON)

    def to_json(self) -> dict[str, Any]:
        return {"ps_grid_nm": self.ps_grid_nm, "grid_series_id": self.grid_series_id,
                "tune_series_id": self.tune_series_id, "identification_runs": self.identification_runs,
                "identified": self.identified, "objective": OBJECTIVE, "rows": [asdict(r) for r in self.rows]}


def _say(text: str) -> None:
    print(f"closed-loop: {text}", file=sys.stderr, flush=True)


def _sweep_optimum(result: SweepResult, frequency_hz: float) -> tuple[float, float]:
    f = next(f for f in result.frequencies if f.frequency_hz == frequency_hz)
    ps = argmin_ps(f.rows, "exergy_in_j")
    return ps, next(r.exergy_in_j for r in f.rows if r.ps_nm == ps)


def measure_on_rig(truth: PlantTruth, base: ExperimentConfig, data_dir: Path, frequencies_hz: list[float],
                   grid_nm: list[float]) -> tuple[int, int, dict, dict]:
    """The grid and the tune series on the truth rig: (grid id, tune id, grid optimum per
    frequency, tune optimum per frequency with its runs)."""
    from hardware.sim_rig import SimRig
    from server.control.rig_service import RigService
    from server.series.plan import SeriesPlan
    from server.series.result import grid_curves

    config = with_updates(base, {"trajectory": {"kind": "sine"}}).model_dump(mode="json")
    svc = RigService(SimRig(truth=truth), data_dir, clock=UnpacedClock()).start()
    try:
        ids = []
        for plan in ({"kind": "grid", "grid": {"trajectory.frequency_hz": frequencies_hz, "controller.ps_nm": grid_nm}},
                     {"kind": "tune", "grid": {"trajectory.frequency_hz": frequencies_hz},
                      "tune": {"controller.ps_nm": [min(grid_nm), max(grid_nm)]}}):
            body = {**plan, "objective": OBJECTIVE, "config": config}
            series_id = svc.start_series(body)
            _say(f"series {series_id} ({plan['kind']}) on the truth rig")
            rec = svc.wait_series(series_id)
            if rec.status != "done":
                raise RuntimeError(f"series {series_id} ended {rec.status}: {rec.cause}")
            ids.append((series_id, SeriesPlan.model_validate(rec.plan), svc.writer.call("series_runs", series_id),
                        rec.optimum))
    finally:
        svc.shutdown()
    (grid_id, grid_plan, grid_runs, _), (tune_id, _, _, tune_opt) = ids
    grid_best = {}
    for curve in grid_curves(grid_plan, grid_runs):
        opt = curve.optimum_document()
        grid_best[curve.fixed["trajectory.frequency_hz"]] = (opt["values"]["controller.ps_nm"], opt["objective"])
    per_point = tune_opt.get("per_point", [tune_opt])
    tune_best = {o["values"]["trajectory.frequency_hz"]: (o["values"]["controller.ps_nm"], o["objective"], o["n_runs"])
                 for o in per_point}
    return grid_id, tune_id, grid_best, tune_best


def run_closed_loop(truth: PlantTruth, base: ExperimentConfig, out_dir: Path, frequencies_hz: list[float],
                    ps_range_nm: tuple[float, float, float], executor: Any = None) -> ClosedLoopResult:
    from server.studies.identification_output import identified_config
    from server.studies.identification_study import run_identification_study

    grid = ps_grid_nm(*ps_range_nm)
    step = ps_range_nm[2]
    grid_id, tune_id, grid_best, tune_best = measure_on_rig(truth, base, out_dir / "rig-data", frequencies_hz, grid)
    _say("identifying the truth rig from its procedures")
    ident, _, ident_runs = run_identification_study(truth, base, out_dir / "identification", executor)
    identified = identified_config(base, ident)
    _say("offline sweeps of the nominal and the identified model")
    nominal_sweep = run_sweep(base, frequencies_hz, grid, executor=executor)
    identified_sweep = run_sweep(identified, frequencies_hz, grid, executor=executor)
    rows = []
    for f in frequencies_hz:
        nom, nom_j = _sweep_optimum(nominal_sweep, f)
        idf, idf_j = _sweep_optimum(identified_sweep, f)
        rig, rig_j = grid_best[f]
        tune, tune_j, tune_runs = tune_best[f]
        rows.append(FrequencyRow(f, calculated_ps_for(sweep_config(base, f, grid[0])), nom, nom_j, idf, idf_j, rig, rig_j,
                                 tune, tune_j, tune_runs, abs(idf - rig) <= step + 1e-9, abs(nom - rig) <= step + 1e-9))
    return ClosedLoopResult(grid, grid_id, tune_id, ident_runs, ident.values(identifiable_only=True), rows, identified)


def closed_loop_markdown(result: ClosedLoopResult) -> str:
    step = result.ps_grid_nm[1] - result.ps_grid_nm[0] if len(result.ps_grid_nm) > 1 else 0.0
    lines = ["# The closed loop: measure, identify, predict, confirm", "",
             f"Optimal constant p_s (Nm) and its inlet exergy per period (J) on the simulated rig with a hidden "
             f"truth; rig grid: series {result.grid_series_id} ({len(result.ps_grid_nm)} values per frequency, "
             f"step {step:g} Nm), rig tune: series {result.tune_series_id}.", "",
             "| f (Hz) | calculated (3.13) | offline, nominal | offline, identified | rig grid | rig tune (runs) | "
             "identified within a step | nominal within a step |", "|---|---|---|---|---|---|---|---|"]
    for r in result.rows:
        lines.append(f"| {r.frequency_hz:g} | {r.calculated_nm:.1f} | {r.offline_nominal_nm:g} ({r.offline_nominal_j:.2f}) | "
                     f"{r.offline_identified_nm:g} ({r.offline_identified_j:.2f}) | {r.rig_grid_nm:g} ({r.rig_grid_j:.2f}) | "
                     f"{r.rig_tune_nm:g} ({r.rig_tune_j:.2f}, {r.rig_tune_runs}) | "
                     f"{'yes' if r.identified_within_step else 'no'} | {'yes' if r.nominal_within_step else 'no'} |")
    lines += ["", "Identified values (identifiable ones): " + ", ".join(f"{k} = {v:.4g}" for k, v in result.identified.items())]
    return "\n".join(lines) + "\n"


def write_closed_loop(out_dir: Path, result: ClosedLoopResult) -> list[Path]:
    """closed-loop.json, closed-loop.md, and the grid series' result in grid-series/ (objective
    against p_s per frequency, with the offline curves of the nominal and the identified model)."""
    from server.runs.storage import RunStore
    from server.series.plan import SeriesPlan
    from server.series.result import add_offline, curves_of, result_document, write_result_dir

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "closed-loop.json").write_text(json.dumps(result.to_json(), indent=1))
    (out_dir / "closed-loop.md").write_text(closed_loop_markdown(result))
    store = RunStore.in_dir(out_dir / "rig-data", readonly=True)
    try:
        rec = store.get_series(result.grid_series_id)
        runs = store.series_runs(result.grid_series_id)
    finally:
        store.close()
    plan = SeriesPlan.model_validate(rec.plan)
    curves = curves_of(plan, runs)
    nominal = plan.run_config({}, {})
    add_offline(curves, plan, {"nominal": nominal, **({"identified": result.identified_config}
                                                      if result.identified_config is not None else {})})
    written = write_result_dir(out_dir / "grid-series", result_document(rec, plan, runs, curves))
    return [out_dir / "closed-loop.json", out_dir / "closed-loop.md", *written]
