"""`ppam study identification --truth TRUTH.toml --out DIR`.

Record the procedures on the simulated rig with that hidden truth (non-ideal sensors: 4096
encoder counts, filtered velocity, 3 mbar noise and a 12-bit converter on the pressures),
identify the model from those runs, and compare nominal, identified and truth models in the
controller of the truth rig (ppam_core.studies.model_comparison).

The rig's runs stay in DIR/rig-data (runs.sqlite): `ppam identify --run ID --data DIR/rig-data`
repeats the fit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ppam_core.config import ExperimentConfig, build_config
from ppam_core.identification.fit import Identification, identify
from ppam_core.identification.menu import parse_keys
from ppam_core.signals import N_SIGNALS
from ppam_core.studies.model_comparison import ModelComparison, compare_models
from ppam_core.studies.sweep import ps_grid_nm
from ppam_core.truth import PlantTruth
from server.control.procedures import PROCEDURES
from server.runs.identification_records import run_records
from server.studies.figures import _label_axes, _save, _subplots
from server.studies.identification_output import identified_config, markdown, write_identification

RECORDED = ("tracking", "closed-oscillation")
KEYS = ",".join(["model.pendulum.m1_kg", "model.pendulum.friction_nms", "model.pneumatics.polytropic_n",
                 "model.pneumatics.dead_volume_ml", *(f"model.pneumatics.valve_c_scale[{i}]" for i in range(N_SIGNALS))])
SENSORS = {"sensors": {"ideal": False}}
ATTEMPTS = 3


def record_procedures(truth: PlantTruth, base: ExperimentConfig, data_dir: Path, seed: int = 0) -> list[int]:
    from hardware.sim_rig import SensorModel, SimRig
    from server.control.rig_service import RigService

    twelve_bit = SensorModel(adc_lsb_v=20.0 / 4096)
    svc = RigService(SimRig(seed=seed, truth=truth, sensors=(twelve_bit, twelve_bit)), data_dir).start()
    ids = []
    try:
        for name in RECORDED:
            cfg = build_config(PROCEDURES[name][0], [base.model_dump(exclude={"run", "trajectory", "energy"}), SENSORS])
            for _attempt in range(ATTEMPTS):
                run_id = svc.start_run(cfg)
                rec = svc.wait_run(run_id, timeout=cfg.run.duration_s * 3 + 30)
                if rec["status"] == "aborted":
                    svc.reset()  # unlatch the trip (its cause, a late tick, is gone) before the next run
                # An aborted run keeps its data up to the trip (on a loaded machine the overrun
                # interlock may stop it): use it when most of the procedure was recorded, else retry.
                if rec["status"] == "done" or (rec["status"] == "aborted" and rec["loop"]
                                               and rec["loop"]["ticks"] * cfg.controller.sample_time_s
                                               >= 0.8 * cfg.run.duration_s):
                    ids.append(run_id)
                    break
            else:
                raise RuntimeError(f"procedure {name}: {ATTEMPTS} runs ended before 80 % of it was recorded")
    finally:
        svc.shutdown()
    return ids


def run_identification_study(truth: PlantTruth, base: ExperimentConfig, out_dir: Path, executor: Any = None,
                             progress=None) -> tuple[Identification, ModelComparison, list[int]]:
    data = out_dir / "rig-data"
    ids = record_procedures(truth, base, data)
    records = run_records(data, ids)
    result = identify(records, parse_keys(KEYS), base, executor=executor, progress=progress)
    write_identification(out_dir / "identification", base, records, result)
    models = {"nominal": base, "identified": identified_config(base, result), "truth": truth.plant_config(base)}
    comparison = compare_models(base, models, truth.plant_config(base), ps_grid_nm(6, 52, 1), executor)
    return result, comparison, ids


def comparison_markdown(comparison: ModelComparison) -> str:
    lines = ["| model in the controller | calculated p_s (Nm) | − truth sweep optimum | tracking RMS (deg) | "
             "exergy in per period (J) | valve action (ms/period) |", "|---|---|---|---|---|---|"]
    for r in comparison.rows:
        lines.append(f"| {r.model} | {r.ps_calculated_nm:.2f} | {r.ps_calculated_nm - comparison.truth_sweep_optimum_nm:+.2f} | "
                     f"{r.rms_error_deg:.3f} | {r.exergy_in_j:.2f} | {r.valve_total_ms:.1f} |")
    return "\n".join(lines) + (f"\n\nTruth rig's sweep optimum (constant p_s of least inlet exergy, 2 Hz, 1 Nm grid): "
                               f"{comparison.truth_sweep_optimum_nm:g} Nm.")


def write_study_output(out_dir: Path, result: Identification, comparison: ModelComparison, ids: list[int]) -> list[Path]:
    doc = {"runs": ids, "identification": result.as_dict(), "comparison": comparison.to_json()}
    paths = [out_dir / "identification_study.json", out_dir / "identification_study.md"]
    paths[0].write_text(json.dumps(doc, indent=2))
    paths[1].write_text("# Identification study\n\n## Identified model\n\n" + markdown(result)
                        + "\n\n## Control of the truth rig with each model (2 Hz, 5°, calculated p_s)\n\n"
                        + comparison_markdown(comparison) + "\n")
    fig, ax = _subplots()
    ax.plot(comparison.sweep_ps_nm, comparison.sweep_exergy_in_j, "k.-", label="truth rig, constant p_s")
    for r, style in zip(comparison.rows, ("r--", "g-", "b:"), strict=False):
        ax.axvline(r.ps_calculated_nm, color=style[0], ls=style[1:], label=f"calculated p_s, {r.model} model")
    ax.set_title("Inlet exergy per period on the truth rig (2 Hz)")
    _label_axes(ax, "p_s (Nm)", "exergy in (J/period)")
    paths.append(_save(fig, out_dir / "identification_ps.png"))
    return paths
