"""What `ppam identify --out DIR` writes: identified.toml, identification.json, identification.md
and the figures (measured against simulated before and after the fit, and the residuals)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import tomli_w

from ppam_core.config import ExperimentConfig
from ppam_core.identification.fit import Identification
from ppam_core.identification.menu import with_values
from ppam_core.identification.record import Record
from server.studies.figures import _label_axes, _save, _subplots


def identified_config(base: ExperimentConfig, result: Identification) -> ExperimentConfig:
    """The nominal model with the identifiable estimates in it (the others keep their nominal)."""
    return with_values(base, result.values(identifiable_only=True))


def identified_toml(base: ExperimentConfig, result: Identification) -> str:
    model = identified_config(base, result).model.model_dump(exclude_none=True)
    header = "# ppam identify: the nominal model with the identified values; use with --config\n"
    return header + tomli_w.dumps({"model": model})


def _fmt(x: float | None, digits: int = 4) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def markdown(result: Identification) -> str:
    lines = ["# Identification", "", f"Records: {', '.join(result.records)}; {result.evaluations} replays, "
             f"{result.wall_s:.1f} s wall.", "",
             "| parameter | initial | identified | ± stderr | bounds | identifiable |", "|---|---|---|---|---|---|"]
    for p in result.parameters:
        lines.append(f"| `{p.key}` | {_fmt(p.initial)} | {_fmt(p.value)} | {_fmt(p.stderr, 2)} | "
                     f"[{p.bounds[0]:g}, {p.bounds[1]:g}] | {'yes' if p.identifiable else '**no**'} |")
    lines += ["", "Residual RMS per channel (simulated − measured):", "",
              "| channel | before | after |", "|---|---|---|"]
    for ch in result.rms_before:
        lines.append(f"| {ch} | {result.rms_before[ch]:.4g} | {result.rms_after[ch]:.4g} |")
    keys = [p.key.rsplit(".", 1)[-1] for p in result.parameters]
    if len(keys) > 1:
        lines += ["", "Correlation matrix:", "", "| | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
        for k, row in zip(keys, result.correlation, strict=True):
            lines.append(f"| {k} | " + " | ".join(_fmt(float(c), 3) for c in row) + " |")
    if result.warnings:
        lines += ["", "Warnings:", ""] + [f"- {w}" for w in result.warnings]
    return "\n".join(lines)


def figures(records: list[Record], result: Identification, out_dir: Path) -> list[Path]:
    paths = []
    for i, rec in enumerate(records):
        t = rec.t_s
        fig, axes = _subplots(3, 1, figsize=(9, 8), sharex=True)
        measured = (np.degrees(rec.theta_rad), rec.p1_bar, rec.p2_bar)
        labels = ("angle (deg)", "p1 (bar gauge)", "p2 (bar gauge)")
        for j, ax in enumerate(axes):
            scale = math.degrees(1.0) if j == 0 else 1.0
            ax.plot(t, measured[j], "k.", ms=1.5, label="measured")
            ax.plot(t, result.simulated_before[i][:, j] * scale, lw=0.8, label="nominal model")
            ax.plot(t, result.simulated_after[i][:, j] * scale, lw=0.8, label="identified model")
            _label_axes(ax, "time (s)" if j == 2 else "", labels[j])
        # the record's name is the user's (a CSV's path): "$...$" in it is no mathtext
        axes[0].set_title(f"{rec.name}: measured and replayed (windows restart from the measured state)", parse_math=False)
        paths.append(_save(fig, out_dir / f"replay_{i + 1}.png"))
        fig, axes = _subplots(3, 1, figsize=(9, 7), sharex=True)
        for j, ax in enumerate(axes):
            scale = math.degrees(1.0) if j == 0 else 1.0
            ax.plot(t, (result.simulated_before[i][:, j] - measured[j] / scale) * scale, lw=0.6, label="nominal")
            ax.plot(t, (result.simulated_after[i][:, j] - measured[j] / scale) * scale, lw=0.6, label="identified")
            _label_axes(ax, "time (s)" if j == 2 else "", "residual " + labels[j])
        axes[0].set_title(f"{rec.name}: residuals, simulated − measured", parse_math=False)
        paths.append(_save(fig, out_dir / f"residuals_{i + 1}.png"))
    return paths


def write_identification(out_dir: Path, base: ExperimentConfig, records: list[Record], result: Identification) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"identified.toml": identified_toml(base, result),
             "identification.json": json.dumps(result.as_dict(), indent=2),
             "identification.md": markdown(result) + "\n"}
    paths = []
    for name, text in files.items():
        (out_dir / name).write_text(text)
        paths.append(out_dir / name)
    return paths + figures(records, result, out_dir)
