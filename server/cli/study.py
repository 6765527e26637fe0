"""`ppam study NAME`: the thesis's simulation experiments (chapter 4.2), one command each.

The CLI only wires things up: configuration from --config/--set, an executor (process pool or
Dask client), a tqdm progress bar on stderr, and the writers of server.studies.output.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ppam_core.config import ConfigError, ExperimentConfig
from ppam_core.studies.grids import DEFAULT_FREQUENCIES_HZ, DEFAULT_PS_RANGE_NM, PS_RANGE_NM, TABLE_4_5_FREQUENCIES_HZ
from server.cli.executors import open_executor

STUDY_NAMES = ("sweep", "table-4.2", "chirp", "robustness", "free-oscillation", "rig-experiments",
               "parameters", "identification", "bangbang-levels", "design", "inverted", "closed-loop")


def _csv(values: tuple[float, ...]) -> str:
    return ",".join(f"{v:g}" for v in values)


def _grid(grid: tuple[float, float, float]) -> str:
    return ":".join(f"{v:g}" for v in grid)


def parse_float_list(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got '{text}'") from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def parse_range(text: str) -> tuple[float, float, float]:
    parts = text.split(":")
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:  # wrong count or not numbers
        raise argparse.ArgumentTypeError(f"expected START:STOP:STEP (Nm), got '{text}'") from None
    if step <= 0 or stop < start:
        raise argparse.ArgumentTypeError(f"'{text}': need STEP > 0 and STOP >= START")
    return start, stop, step


@contextmanager
def progress_bar(name: str) -> Iterator[Callable[[int, int], None]]:
    """tqdm on stderr, created when the study announces how many simulations it runs."""
    from tqdm import tqdm

    bars: list[tqdm] = []

    def update(n_done: int, total: int) -> None:
        if not bars or bars[-1].total != total:
            if bars:
                bars[-1].close()
            bars.append(tqdm(total=total, desc=f"study {name}", unit="sim", file=sys.stderr, dynamic_ncols=True))
        bars[-1].update(n_done)

    try:
        yield update
    finally:
        for bar in bars:
            bar.close()


def run_named_study(name: str, args: argparse.Namespace, cfg: ExperimentConfig, executor: Any, progress) -> Any:
    if name == "sweep":
        from ppam_core.studies.sweep import ps_grid_nm, run_sweep

        frequencies = args.frequencies or list(DEFAULT_FREQUENCIES_HZ)
        ps_values = ps_grid_nm(*(args.ps_range or DEFAULT_PS_RANGE_NM))
        return run_sweep(cfg, frequencies, ps_values, executor, progress)
    if name == "table-4.2":
        from ppam_core.studies.table42 import run_table42

        return run_table42(cfg, executor=executor, progress=progress)
    if name == "chirp":
        from ppam_core.studies.chirp import run_chirp

        return run_chirp(cfg, executor=executor, progress=progress)
    if name == "rig-experiments":
        from ppam_core.studies.rig_experiments import run_rig_experiments

        return run_rig_experiments(cfg, frequencies_hz=args.frequencies or TABLE_4_5_FREQUENCIES_HZ,
                                   ps_range_nm=args.ps_range or PS_RANGE_NM, executor=executor, progress=progress)
    if name == "parameters":
        from ppam_core.studies.parameters import run_parameters

        return run_parameters(cfg, executor=executor, progress=progress)
    if name == "inverted":
        from ppam_core.studies.inverted import PS_RANGE_NM as INVERTED_PS_RANGE_NM
        from ppam_core.studies.inverted import run_inverted

        return run_inverted(cfg, frequencies_hz=args.frequencies or TABLE_4_5_FREQUENCIES_HZ,
                            ps_range_nm=args.ps_range or INVERTED_PS_RANGE_NM, executor=executor, progress=progress)
    if name == "design":
        from ppam_core.studies.design import run_design

        return run_design(cfg)
    if name == "bangbang-levels":
        from ppam_core.studies.bangbang_levels import run_bangbang_levels

        return run_bangbang_levels(cfg, frequencies_hz=args.frequencies or TABLE_4_5_FREQUENCIES_HZ,
                                   executor=executor, progress=progress)
    if name == "robustness":
        from ppam_core.studies.robustness import run_robustness

        return run_robustness(cfg, executor=executor, progress=progress)
    from ppam_core.studies.free_oscillation import DEFAULT_PS_NM, run_free_oscillation

    return run_free_oscillation(cfg, ps_values_nm=args.ps_values or DEFAULT_PS_NM, executor=executor,
                                progress=progress)


def cmd_study(args: argparse.Namespace) -> int:
    from server.cli.common import _config
    from server.studies.output import json_document, markdown, write_study

    cfg = _config(args)
    if args.name == "identification":
        return _identification_study(args, cfg)
    if args.name == "closed-loop":
        return _closed_loop_study(args, cfg)
    if args.truth is not None:
        raise ConfigError(["--truth: only the identification and closed-loop studies take a hidden truth"])
    from ppam_core.studies.runs import load_kernels

    started = time.perf_counter()
    meanwhile = _import_figures if args.out is not None else None
    with open_executor(args.workers, args.dask, warm_up=load_kernels, meanwhile=meanwhile) as executor, \
            progress_bar(args.name) as progress:
        try:
            result = run_named_study(args.name, args, cfg, executor, progress)
        except ValueError as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError([str(exc)]) from None
    written = write_study(args.name, result, args.out) if args.out is not None else []
    elapsed_s = time.perf_counter() - started
    if args.json:
        print(json.dumps(json_document(result)))
    else:
        print(markdown(result))
        if written:
            print(f"\nwrote {len(written)} files to {args.out}")
    print(f"study {args.name}: {elapsed_s:.1f} s wall", file=sys.stderr)
    return 0


def _import_figures() -> None:
    """matplotlib's import (~0.4 s), done while the workers simulate rather than after them."""
    import server.studies.figures  # noqa: F401


def _hidden_truth(args: argparse.Namespace):
    """The study's hidden truth (--truth, validated like a configuration) and its --out DIR, both required."""
    from ppam_core.config import read_toml_text
    from ppam_core.truth import parse_truth

    if args.truth is None or args.out is None:
        raise ConfigError([f"study {args.name} needs --truth TRUTH.toml (the simulated rig's plant) and --out DIR"])
    source = f"--truth {args.truth}"
    return parse_truth(read_toml_text(args.truth, source), source)


def _identification_study(args: argparse.Namespace, cfg: ExperimentConfig) -> int:
    from server.studies.identification_study import run_identification_study, write_study_output

    truth = _hidden_truth(args)
    started = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    with open_executor(args.workers, args.dask) as executor, progress_bar(args.name) as progress:
        result, comparison, ids = run_identification_study(truth, cfg, args.out, executor, progress)
    write_study_output(args.out, result, comparison, ids)
    doc = {"runs": ids, "identification": result.as_dict(), "comparison": comparison.to_json()}
    if args.json:
        print(json.dumps(doc))
    else:
        from server.studies.identification_study import comparison_markdown

        print(comparison_markdown(comparison))
    print(f"study identification: {time.perf_counter() - started:.1f} s wall", file=sys.stderr)
    return 0


def _closed_loop_study(args: argparse.Namespace, cfg: ExperimentConfig) -> int:
    from ppam_core.studies.grids import TABLE_4_5_FREQUENCIES_HZ
    from server.studies.closed_loop import closed_loop_markdown, run_closed_loop, write_closed_loop

    truth = _hidden_truth(args)
    started = time.perf_counter()
    with open_executor(args.workers, args.dask) as executor:
        result = run_closed_loop(truth, cfg, args.out, list(args.frequencies or TABLE_4_5_FREQUENCIES_HZ),
                                 args.ps_range or (6.0, 52.0, 1.0), executor)
    write_closed_loop(args.out, result)
    print(json.dumps(result.to_json()) if args.json else closed_loop_markdown(result))
    print(f"study closed-loop: {time.perf_counter() - started:.1f} s wall", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction, common: Callable[[argparse.ArgumentParser], None]) -> None:
    p = sub.add_parser("study", help="reproduce a study of the thesis (chapter 4.2; rig-experiments: §4.3 in simulation)",
                       description="Run one of the thesis's simulation studies; figures, JSON and a "
                                   "Markdown comparison with the thesis go to --out DIR.")
    common(p)
    p.add_argument("name", choices=STUDY_NAMES, help="which study")
    p.add_argument("--out", type=Path, help="write NAME.json, NAME.md and the PNG figures here")
    p.add_argument("--workers", type=int, help="worker processes (default: all cores; 1 = in this process)")
    p.add_argument("--dask", metavar="ADDRESS", help="run on a Dask distributed scheduler, e.g. tcp://host:8786")
    p.add_argument("--frequencies", type=parse_float_list, metavar="F1,F2,...",
                   help=f"sweep: trajectory frequencies (Hz), default {_csv(DEFAULT_FREQUENCIES_HZ)} "
                        f"(rig-experiments: {_csv(TABLE_4_5_FREQUENCIES_HZ)})")
    p.add_argument("--ps-range", type=parse_range, metavar="START:STOP:STEP",
                   help=f"sweep: constant p_s grid in Nm, STOP included (default {_grid(DEFAULT_PS_RANGE_NM)}; "
                        f"rig-experiments: {_grid(PS_RANGE_NM)})")
    p.add_argument("--ps-values", type=parse_float_list, metavar="P1,P2,...",
                   help="free-oscillation: the p_s values (Nm) to release from")
    p.add_argument("--truth", type=Path, metavar="TRUTH.toml",
                   help="identification, closed-loop: the simulated rig's hidden [model.*] values")
    p.set_defaults(func=cmd_study)
