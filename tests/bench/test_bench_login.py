"""Login to a usable dashboard (target <= 3 s), in headless Chromium on a real `ppam serve`: from
pressing Log in to the page connected, its EMERGENCY STOP on screen and this browser's own form
built (its lease line says who it is). The first login (viser's client unpacked and compiled
cold) and a second one in a new browser context (the same Chromium), as a lab member logging in
again would. Run with `make bench`; skipped under `make test` (tests/test_browser.py logs in)."""

from __future__ import annotations

import re
import time

import pytest
from browser_session import VIEWPORT, served_and_chromium_at_its_own_rate
from serve_process import TOKEN

TARGET_S = 3.0


def login_to_usable_s(browser, url: str, name: str) -> float:
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(url + "/login")
    page.get_by_label("Operator name").fill(name)
    page.get_by_label("Operator token").fill(TOKEN)
    t0 = time.monotonic()
    page.get_by_role("button", name="Log in").click()
    page.get_by_role("button", name="EMERGENCY STOP").wait_for()
    page.get_by_text("Connected").wait_for()
    page.get_by_text(re.compile(rf"^{name}(,|:)")).wait_for()  # this browser's own form is built
    elapsed = time.monotonic() - t0
    page.context.close()
    return elapsed


def test_bench_login_to_a_usable_dashboard(benchmark, figure, tmp_path) -> None:
    if benchmark.disabled:
        pytest.skip("a browser benchmark: run by `make bench`")
    with served_and_chromium_at_its_own_rate(tmp_path / "data") as (served, browser):
        first = benchmark.pedantic(lambda: login_to_usable_s(browser, served.url, "Ada"), rounds=1, iterations=1)
        again = [login_to_usable_s(browser, served.url, f"Bob{k}") for k in range(3)]
    figure("dashboard: login to usable, first browser", first, "s", at_most=TARGET_S)
    figure("dashboard: login to usable, a new browser context (worst of 3)", max(again), "s", at_most=TARGET_S)
