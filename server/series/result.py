"""The result of a series (Figures 4.8/4.19 in the lab's hands): per point of the keys it holds
fixed (for instance per frequency), the objective against the key it varies, mean and spread
over repeats, the optimum marked, beside the offline sweep of the nominal model and of the
configured (identified) model where that differs, and the calculated p_s of (3.13).
As JSON, CSV, Markdown and PNG.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ppam_core.config import ExperimentConfig, build_config, with_updates
from ppam_core.params import calculated_ps_for
from server.runs.series_store import SeriesRecord, SeriesRun
from server.series.plan import OBJECTIVE_UNITS, PS_KEY, SeriesPlan
from server.series.progress import objective_of, optimum_document_of_point

OFFLINE_MAX_POINTS = 24  # offline points per curve across the rig's range, beside the rig's own values


@dataclass
class CurveRow:
    x: float
    mean: float | None
    spread: float  # the standard deviation over the repeats (0 for one run)
    n: int
    tracking_rms_deg: float | None
    run_ids: list[int]


@dataclass
class Curve:
    fixed: dict[str, float]
    x_key: str
    objective: str
    rows: list[CurveRow]
    tracking_max_deg: float | None = None
    tuned: dict[str, Any] | None = None  # a tune's own optimum (search result), else None
    ps_calculated_nm: float | None = None
    offline: dict[str, list[tuple[float, float]]] = field(default_factory=dict)

    def best_row(self) -> CurveRow | None:
        ok = [r for r in self.rows if r.mean is not None and (
            self.tracking_max_deg is None or (r.tracking_rms_deg is not None and r.tracking_rms_deg <= self.tracking_max_deg))]
        return min(ok, key=lambda r: (r.mean, r.x)) if ok else None

    def optimum_document(self) -> dict[str, Any] | None:
        if self.tuned is not None:
            return self.tuned
        best = self.best_row()
        if best is None:
            return None
        xs = [r.x for r in self.rows]
        i = xs.index(best.x)
        step = min((abs(xs[j] - best.x) for j in (i - 1, i + 1) if 0 <= j < len(xs)), default=0.0)
        return {"values": {**self.fixed, self.x_key: best.x}, "objective": best.mean,
                "uncertainty": {self.x_key: step / 2.0, "objective": best.spread / math.sqrt(best.n)},
                "n_runs": sum(r.n for r in self.rows)}

    def as_dict(self) -> dict[str, Any]:
        return {"fixed": self.fixed, "x_key": self.x_key, "objective": self.objective,
                "rows": [r.__dict__ for r in self.rows], "optimum": self.optimum_document(),
                "ps_calculated_nm": self.ps_calculated_nm,
                "offline": {k: [list(p) for p in v] for k, v in self.offline.items()}}


def x_key_of(plan: SeriesPlan) -> str:
    """The key a curve runs along: the tuned key, else p_s when gridded, else the last grid key."""
    if plan.tune_key is not None:
        return plan.tune_key
    return PS_KEY if PS_KEY in plan.grid else list(plan.grid)[-1]


def grid_curves(plan: SeriesPlan, runs: list[SeriesRun]) -> list[Curve]:
    """Per combination of the keys other than the curve's, its counted runs pooled by value."""
    x_key = x_key_of(plan)
    others = [k for k in plan.grid if k != x_key]
    groups: dict[tuple, list[SeriesRun]] = {}
    for fixed in plan.points():
        groups.setdefault(tuple(fixed[k] for k in others), [])
    for r in runs:
        if r.counted:
            groups.setdefault(tuple(r.values[k] for k in others), []).append(r)
    curves = []
    for combo, members in groups.items():
        by_x: dict[float, list[SeriesRun]] = {}
        for r in members:
            by_x.setdefault(round(r.values[x_key], 9), []).append(r)
        rows = []
        for x in sorted(by_x):
            rs = by_x[x]
            objs = [r.objective for r in rs if r.objective is not None]
            tracks = [r.tracking_rms_deg for r in rs if r.tracking_rms_deg is not None]
            mean = sum(objs) / len(objs) if objs else None
            spread = math.sqrt(sum((o - mean) ** 2 for o in objs) / (len(objs) - 1)) if len(objs) > 1 else 0.0
            rows.append(CurveRow(x, mean, spread, len(rs), sum(tracks) / len(tracks) if tracks else None,
                                 [r.run_id for r in rs]))
        curves.append(Curve(dict(zip(others, combo, strict=True)), x_key, plan.objective, rows, plan.tracking_max_deg))
    return curves


def curves_of(plan: SeriesPlan, runs: list[SeriesRun]) -> list[Curve]:
    curves = grid_curves(plan, runs)
    if plan.kind == "tune":
        for point, curve in enumerate(curves):
            curve.tuned = optimum_document_of_point(plan, runs, point)
    return curves


def optimum_document(plan: SeriesPlan, runs: list[SeriesRun]) -> dict[str, Any] | None:
    """The series' `optimum`: with one point (one frequency, say) that point's; with several,
    `per_point` lists each and the top-level fields are the point of least objective."""
    found = [opt for c in curves_of(plan, runs) if (opt := c.optimum_document()) is not None]
    if not found:
        return None
    if len(found) == 1:
        return found[0]
    return {**min(found, key=lambda o: o["objective"]), "per_point": found}


def _offline_xs(curve: Curve, plan: SeriesPlan) -> list[float]:
    """The rig's values and an even spread over their range (at most OFFLINE_MAX_POINTS)."""
    if plan.kind == "tune":
        lo, hi = plan.tune[curve.x_key]
        rig = [r.x for r in curve.rows]
    else:
        rig = list(plan.grid[curve.x_key])
        lo, hi = min(rig), max(rig)
    n = min(OFFLINE_MAX_POINTS, int(round((hi - lo) / max(plan.resolution, 1e-9))) + 1) if hi > lo else 1
    spread = [round(lo + (hi - lo) * i / max(n - 1, 1), 6) for i in range(n)]
    return sorted(set(spread) | set(rig)) if len(rig) + n <= 2 * OFFLINE_MAX_POINTS else spread


def add_offline(curves: list[Curve], plan: SeriesPlan, model_labels: dict[str, ExperimentConfig] | None = None) -> None:
    """The offline sweep beside each curve: the nominal model (the thesis's, defaults) and the
    configured model when it differs (values applied from an identification), plus (3.13)."""
    from ppam_core.simulate import simulate

    base = plan.run_config({}, {})
    nominal = with_updates(base, {"model": build_config({}).model.model_dump()})
    models = model_labels or ({"nominal": nominal} if base.model == nominal.model else
                              {"nominal": nominal, "identified": base})
    for curve in curves:
        probe = plan.run_config({}, {**curve.fixed, curve.x_key: _offline_xs(curve, plan)[0]})
        curve.ps_calculated_nm = calculated_ps_for(probe)
        for label, model_cfg in models.items():
            points = []
            for x in _offline_xs(curve, plan):
                cfg = with_updates(plan.run_config({}, {**curve.fixed, curve.x_key: x}),
                                   {"model": model_cfg.model.model_dump()})
                obj = objective_of(simulate(cfg).summary(), plan.objective)
                if obj is not None:
                    points.append((x, obj))
            curve.offline[label] = points


def result_document(rec: SeriesRecord, plan: SeriesPlan, runs: list[SeriesRun], curves: list[Curve]) -> dict[str, Any]:
    return {"series_id": rec.id, "status": rec.status, "kind": plan.kind, "objective": plan.objective,
            "objective_unit": OBJECTIVE_UNITS[plan.objective], "x_key": x_key_of(plan),
            "curves": [c.as_dict() for c in curves], "n_runs": sum(1 for r in runs if r.counted)}


def result_csv(curves: list[Curve]) -> str:
    out = io.StringIO()
    fixed_keys = list(curves[0].fixed) if curves else []
    w = csv.writer(out, lineterminator="\n")
    if not curves:
        return ""
    unit = OBJECTIVE_UNITS[curves[0].objective]
    w.writerow([*fixed_keys, curves[0].x_key, f"{curves[0].objective} mean ({unit}/period)",
                f"{curves[0].objective} spread ({unit}/period)", "runs", "tracking_rms_deg", "run_ids", "optimum"])
    for c in curves:
        opt = c.optimum_document()
        best_x = None if opt is None else opt["values"][c.x_key]
        for r in c.rows:
            w.writerow([*(c.fixed[k] for k in fixed_keys), r.x, "" if r.mean is None else f"{r.mean:.6g}",
                        f"{r.spread:.6g}", r.n, "" if r.tracking_rms_deg is None else f"{r.tracking_rms_deg:.6g}",
                        " ".join(map(str, r.run_ids)), int(best_x is not None and abs(r.x - best_x) < 1e-9)])
    return out.getvalue()


def _fmt_fixed(fixed: dict[str, float]) -> str:
    return ", ".join(f"{k} = {v:g}" for k, v in fixed.items()) or "all runs"


def result_markdown(doc: dict[str, Any]) -> str:
    unit = doc["objective_unit"]
    lines = [f"# Series {doc['series_id']} ({doc['kind']}, {doc['status']})", "",
             f"Objective: {doc['objective']} per period ({unit}), against {doc['x_key']}; {doc['n_runs']} runs.", ""]
    for c in doc["curves"]:
        opt = c["optimum"]
        lines += [f"## {_fmt_fixed(c['fixed'])}", ""]
        if opt is not None:
            unc = opt.get("uncertainty", {})
            lines.append(f"Optimum: {c['x_key']} = {opt['values'][c['x_key']]:g} ± {unc.get(c['x_key'], 0):g}, "
                         f"{opt['objective']:.3g} {unit}/period ({opt.get('n_runs', '?')} runs).")
        if c["ps_calculated_nm"] is not None:
            lines.append(f"Calculated p_s (3.13): {c['ps_calculated_nm']:.2f} Nm.")
        for label, pts in c["offline"].items():
            if pts:
                x, y = min(pts, key=lambda p: (p[1], p[0]))
                lines.append(f"Offline {label} model: least {y:.3g} {unit}/period at {x:g}.")
        lines += ["", f"| {c['x_key']} | mean ({unit}) | spread | runs | RMS (deg) |", "|---|---|---|---|---|"]
        for r in c["rows"]:
            mean = "—" if r["mean"] is None else f"{r['mean']:.3f}"
            rms = "—" if r["tracking_rms_deg"] is None else f"{r['tracking_rms_deg']:.3f}"
            lines.append(f"| {r['x']:g} | {mean} | {r['spread']:.3f} | {r['n']} | {rms} |")
        lines.append("")
    return "\n".join(lines)


def result_png(doc: dict[str, Any]) -> bytes:
    from matplotlib.figure import Figure

    curves = doc["curves"]
    n = max(1, len(curves))
    fig = Figure(figsize=(7.5, 2.6 * n + 0.6))
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    unit = doc["objective_unit"]
    for ax, c in zip(axes, curves, strict=False):
        rows = [r for r in c["rows"] if r["mean"] is not None]
        if rows:
            ax.errorbar([r["x"] for r in rows], [r["mean"] for r in rows], yerr=[r["spread"] for r in rows],
                        fmt="o-", color="C0", ms=4, lw=1, capsize=2, label="rig runs")
        styles = {"nominal": ("C1", "--"), "identified": ("C2", "-.")}
        for label, pts in c["offline"].items():
            if pts:
                color, ls = styles.get(label, ("C3", ":"))
                ax.plot([p[0] for p in pts], [p[1] for p in pts], ls=ls, color=color, lw=1, label=f"offline, {label}")
        opt = c["optimum"]
        if opt is not None:
            ax.plot([opt["values"][c["x_key"]]], [opt["objective"]], marker="*", ms=13, color="C3", ls="none",
                    label=f"optimum {opt['values'][c['x_key']]:g}")
        if c["ps_calculated_nm"] is not None and c["x_key"] == PS_KEY:
            ax.axvline(c["ps_calculated_nm"], color="0.4", lw=0.8, ls=":", label=f"(3.13) {c['ps_calculated_nm']:.1f}")
        ax.set_title(_fmt_fixed(c["fixed"]), fontsize=9)
        ax.set_ylabel(f"{doc['objective']} ({unit}/period)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", ncol=3)
    axes[-1].set_xlabel("p_s (Nm)" if doc["x_key"] == PS_KEY else doc["x_key"], fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def write_result_dir(out: Path, doc: dict[str, Any]) -> list[Path]:
    import json

    out.mkdir(parents=True, exist_ok=True)
    curves_csv = result_csv([curve_from(c) for c in doc["curves"]])
    files = {"result.json": json.dumps(doc, indent=1), "result.csv": curves_csv, "result.md": result_markdown(doc)}
    paths = []
    for name, text in files.items():
        (out / name).write_text(text)
        paths.append(out / name)
    (out / "result.png").write_bytes(result_png(doc))
    return [*paths, out / "result.png"]


def curve_from(c: dict[str, Any]) -> Curve:
    curve = Curve(c["fixed"], c["x_key"], c["objective"], [CurveRow(**r) for r in c["rows"]])
    curve.tuned = c["optimum"]
    return curve
