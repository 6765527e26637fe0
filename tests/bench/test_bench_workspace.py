"""The workspace's figures, in headless Chromium on a real `ppam serve`: login to a
usable dashboard and workspace (target <= 3 s), opening a 600 s run for review (<= 2 s), and the
comparison with the simulation (<= 3 s). Run with `make bench`; the numbers go to
docs/performance.md (section "Plot workspace"). Under `make test` (benchmarks disabled) it is
skipped: test_workspace_browser covers the same paths functionally.

The 600 s run is stored the way the controller stores one (RunStore chunks of 100 ms, summary,
events) from the offline simulation of its configuration: running 600 s through the real-time
loop would take 10 minutes and measure the same reads.
"""

from __future__ import annotations

import json
import time

import httpx
import numpy as np
import pytest
from serve_process import TOKEN, start_serve, stop_serve

from ppam_core.config import build_config
from ppam_core.simulate import simulate
from server.runs.storage import RunStore

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
CHUNK_TICKS = 50
TARGETS_S = {"login_to_dashboard_usable_s": 3.0, "open_600s_run_for_review_s": 2.0,
             "compare_60s_run_with_simulation_s": 3.0, "compare_600s_run_with_simulation_s": 3.0}


def store_simulated_run(store: RunStore, duration_s: float) -> int:
    cfg = build_config({"run": {"duration_s": duration_s}, "energy": {"start_s": 2.0}})
    sim = simulate(cfg)
    run_id = store.create_run(cfg.model_dump(mode="json"), {"ppam": "bench", "git": "bench"}, "sim", "running")
    store.add_event(run_id, 0.0, "start", {"ticks": sim.records.shape[0], "period_s": cfg.controller.sample_time_s})
    n = sim.records.shape[0]
    extra = np.column_stack([sim.accumulators[1:], np.zeros((n, 2))])
    for chunk, tick0 in enumerate(range(0, n, CHUNK_TICKS)):
        store.append_chunk(run_id, chunk, tick0, sim.records[tick0:tick0 + CHUNK_TICKS], extra[tick0:tick0 + CHUNK_TICKS])
    store.set_status(run_id, "done", {**sim.summary(), "end": "completed"}, {"ticks": n, "missed": 0,
                                                                              "period_s": cfg.controller.sample_time_s})
    return run_id


def test_bench_workspace_login_review_and_compare(benchmark, tmp_path) -> None:
    if benchmark.disabled:
        pytest.skip("a browser benchmark: run by `make bench`")
    data = tmp_path / "data"
    data.mkdir()
    store = RunStore.in_dir(data)
    long_id = store_simulated_run(store, 600.0)
    short_id = store_simulated_run(store, 60.0)
    store.close()
    served = start_serve(data)
    figures: dict[str, float] = {}
    try:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.set_default_timeout(60_000)
            page.goto(served.url + "/login")
            page.get_by_label("Operator name").fill("Bench")
            page.get_by_label("Operator token").fill(TOKEN)
            t0 = time.monotonic()
            page.get_by_role("button", name="Log in").click()
            page.get_by_role("button", name="EMERGENCY STOP").wait_for()
            page.get_by_text("Connected").wait_for()
            figures["login_to_dashboard_usable_s"] = time.monotonic() - t0

            t0 = time.monotonic()
            page.goto(served.url + "/workspace")
            page.get_by_role("status", name="Run status").filter(has_text="Live:").wait_for()
            figures["workspace_page_usable_s"] = time.monotonic() - t0

            def review(run_id: int) -> float:
                t0 = time.monotonic()
                page.get_by_label("Run to show").select_option(str(run_id))
                page.get_by_role("status", name="Run status").filter(has_text=f"Run {run_id}: completed").wait_for()
                page.get_by_text("Min/max decimated").wait_for()
                return time.monotonic() - t0

            def compare() -> float:
                t0 = time.monotonic()
                page.get_by_role("button", name="Compare with simulation").click()
                page.get_by_role("table", name="Energy side by side").get_by_role("columnheader", name="simulation").wait_for()
                elapsed = time.monotonic() - t0
                page.get_by_role("button", name="Compare with simulation").click()  # off again
                return elapsed

            figures["open_600s_run_for_review_s"] = benchmark.pedantic(lambda: review(long_id), rounds=1, iterations=1)
            figures["compare_600s_run_with_simulation_s"] = compare()
            figures["open_60s_run_for_review_s"] = review(short_id)
            figures["compare_60s_run_with_simulation_s"] = compare()
            browser.close()
        with httpx.Client(base_url=served.url, timeout=60) as api:
            for name, params in (("whole", {"max_points": 3000}), ("zoom_1s", {"t0": 300, "t1": 301, "max_points": 3000})):
                t0 = time.monotonic()
                api.get(f"/api/runs/{long_id}/samples", params=params).raise_for_status()
                figures[f"api_samples_600s_{name}_s"] = time.monotonic() - t0
            t0 = time.monotonic()
            size = len(api.get(f"/api/runs/{short_id}/data.mcap").content)
            figures["api_mcap_60s_run_s"] = time.monotonic() - t0
            figures["mcap_60s_run_mb"] = size / 1e6
    finally:
        stop_serve(served)
    benchmark.extra_info.update(figures)
    print(json.dumps({k: round(v, 3) for k, v in figures.items()}))
    for name, target_s in TARGETS_S.items():  # printed beside the target; a shared VM's load decides
        print(f"{name}: {figures[name]:.2f} s (target <= {target_s:g} s)")
