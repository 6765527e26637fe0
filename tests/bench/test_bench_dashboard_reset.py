"""Reset after a trip, shown by the dashboard, with and without the plot workspace open in the same
browser during the run (target <= 1 s: the dashboard refreshes its status at 2 Hz), in headless
Chromium on a real `ppam serve`: from the page's pointerdown on Reset, as it records it, to
"State: idle" in its DOM (Playwright's own actionability checks before the click are not the
dashboard's; the dashboard is brought to the front first, as a user's click on it would). Beside
it `POST /api/reset` with the workspace open. Run with `make bench`; skipped under `make test`
(tests/test_workspace_browser.py checks the same path functionally)."""

from __future__ import annotations

import time

import httpx
import pytest
from browser_session import served_and_chromium_at_its_own_rate
from serve_process import AUTH, TOKEN, wait_status

TARGET_S, API_TARGET_MS = 1.0, 100.0
ROUNDS = 3
# the page's own clock: its pointerdown on Reset, and the first time its text says the rig is idle
MARK_RESET = """() => {
  window.__resetAt = window.__idleAt = null;
  document.addEventListener('pointerdown', () => { window.__resetAt = window.__resetAt || performance.now(); },
                            {capture: true, once: true});
  const poll = setInterval(() => {
    if (window.__resetAt !== null && /State:\\s*idle/.test(document.body.innerText)) {
      window.__idleAt = performance.now();
      clearInterval(poll);
    }
  }, 5);
}"""


def reset_shown_s(page, url: str) -> float:
    """One run started from the dashboard, tripped through the API mid-run, reset from the dashboard."""
    with httpx.Client(base_url=url, headers=AUTH, timeout=30.0) as token:
        page.get_by_role("tab", name="Control").click()
        page.get_by_role("button", name="Start", exact=True).click()
        page.get_by_text("Run started").first.wait_for()
        run_id = token.get("/api/runs").json()[0]["id"]
        assert wait_status(token, run_id, ("running",))["status"] == "running"
        time.sleep(2.0)  # mid-run: the workspace, when open, drawing it
        assert token.post("/api/estop").status_code == 200
        page.get_by_role("alert").filter(has_text="TRIPPED").wait_for()
    page.bring_to_front()
    page.evaluate(MARK_RESET)
    page.get_by_role("button", name="Reset").click()
    page.wait_for_function("() => window.__idleAt !== null")
    return page.evaluate("() => (window.__idleAt - window.__resetAt) / 1000")


def test_bench_reset_shown_with_and_without_the_workspace_open(benchmark, figure, tmp_path) -> None:
    if benchmark.disabled:
        pytest.skip("a browser benchmark: run by `make bench`")
    with served_and_chromium_at_its_own_rate(tmp_path / "data") as (served, browser):
        page = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
        page.goto(served.url + "/login")
        page.get_by_label("Operator name").fill("Ada")
        page.get_by_label("Operator token").fill(TOKEN)
        page.get_by_role("button", name="Log in").click()
        page.get_by_role("button", name="Take control").click()
        page.get_by_text("Ada, you have control").wait_for()
        alone = [reset_shown_s(page, served.url) for _ in range(ROUNDS)]
        workspace = page.context.new_page()
        workspace.goto(served.url + "/workspace")
        workspace.get_by_role("region", name="Plots").get_by_role("article").first.wait_for()
        beside = benchmark.pedantic(lambda: [reset_shown_s(page, served.url) for _ in range(ROUNDS)],
                                    rounds=1, iterations=1)
        with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as token:
            token.post("/api/lease", json={"force": True})
            api_ms = []
            for _ in range(ROUNDS):
                assert token.post("/api/estop").status_code == 200
                while token.get("/api/health").json()["controller"]["state"] != "tripped":
                    time.sleep(0.05)
                t0 = time.perf_counter()
                assert token.post("/api/reset").status_code == 200
                api_ms.append((time.perf_counter() - t0) * 1000)
    figure(f"dashboard: Reset to idle shown (worst of {ROUNDS})", max(alone), "s", at_most=TARGET_S)
    figure(f"dashboard: Reset to idle shown, workspace open (worst of {ROUNDS})", max(beside), "s", at_most=TARGET_S)
    figure(f"POST /api/reset, workspace open (worst of {ROUNDS})", max(api_ms), "ms", at_most=API_TARGET_MS)
