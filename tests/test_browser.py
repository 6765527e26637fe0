"""The dashboard in headless Debian Chromium (Playwright), through the real `ppam serve`, one
operator: log in, a bad field refused by name and range, set the trajectory frequency, start a
run, watch the live plot move, e-stop it, reset, run a valve test, download the energy report;
the rig check panel. (Two browsers at once: tests/test_browser_two.py.)"""

from __future__ import annotations

import re
import time
from pathlib import Path

import httpx
import pytest
from browser_session import canvas_png, outcome, shot
from playwright.sync_api import expect
from serve_process import AUTH, TOKEN, Served, fresh_service, wait_status

from ppam_core.config import load_config
from ppam_core.params import calculated_ps_for

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def page(browser):
    """The operator's browser: logged in by the session test, then used for the rig check (each
    login costs Chromium seconds of CPU: viser's 2.5 MB client unpacked and compiled anew)."""
    page = browser.new_page(viewport={"width": 1500, "height": 1100}, accept_downloads=True)
    yield page
    page.context.close()


def test_operator_session_end_to_end(served: Served, op: httpx.Client, page, tmp_path: Path) -> None:
    op.delete("/api/lease")  # the shared service in its starting state, the lease free for the browser's session
    api = httpx.Client(base_url=served.url, timeout=30.0)

    # log in
    page.goto(served.url + "/")
    assert page.url.endswith("/login")
    page.get_by_label("Operator name").fill("Ada")
    page.get_by_label("Operator token").fill("not-the-token")
    page.get_by_role("button", name="Log in").click()
    page.get_by_role("alert").filter(has_text="not the operator token").wait_for()
    page.get_by_label("Operator name").fill("Ada")
    page.get_by_label("Operator token").fill(TOKEN)
    t0 = time.monotonic()
    page.get_by_role("button", name="Log in").click()
    page.get_by_role("button", name="EMERGENCY STOP").wait_for()
    page.get_by_text("Connected").wait_for()
    print(f"dashboard usable {time.monotonic() - t0:.2f} s after login")
    shot(page, "01_control")

    # a bad value is refused by name and range; the configuration keeps the old one
    page.get_by_role("tab", name="Trajectory").click()
    freq = page.get_by_label("Frequency (Hz)", exact=True)
    freq.fill("9")
    page.get_by_text(re.compile(r"trajectory\.frequency_hz = 9.*\[0\.1, 4\]")).first.wait_for()
    assert api.get("/api/config").json()["trajectory"]["frequency_hz"] == 2.0
    shot(page, "02_bad_frequency")

    # set the frequency and a long enough duration; the preview and the config follow
    freq.fill("1.5")
    page.get_by_label("Duration (s)", exact=True).fill("90")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        cfg = api.get("/api/config").json()
        if cfg["trajectory"]["frequency_hz"] == 1.5 and cfg["run"]["duration_s"] == 90:
            break
        time.sleep(0.2)
    assert cfg["trajectory"]["frequency_hz"] == 1.5 and cfg["run"]["duration_s"] == 90
    shot(page, "03_trajectory_preview")

    # the Control tab's calculated p_s follows the trajectory (computed once a browser shows it)
    page.get_by_role("tab", name="Control").click()
    ps = calculated_ps_for(load_config(None, ["trajectory.frequency_hz=1.5", "run.duration_s=90"]))
    page.get_by_text(f"Calculated p_s (3.13) for this trajectory: {ps:.2f} Nm").wait_for()

    # start; the live angle plot moves
    page.get_by_role("button", name="Start", exact=True).click()
    page.get_by_text("Run started").first.wait_for()
    run_id = api.get("/api/runs").json()[0]["id"]
    assert wait_status(api, run_id, ("running",))["status"] == "running"
    page.get_by_role("tab", name="Plotting").click()
    page.get_by_text(re.compile(rf"Run {run_id}: t = \d")).wait_for()
    first = canvas_png(page, "Angle")
    for _ in range(60):  # the plot moves with the run's telemetry: wait for it, do not time it
        time.sleep(0.5)
        if canvas_png(page, "Angle") != first:
            break
    else:
        raise AssertionError("the live angle plot did not change in 30 s of a running run")
    shot(page, "04_live_plots")

    # the emergency stop ends it (aborted) and latches
    page.get_by_role("button", name="EMERGENCY STOP").click()
    run = wait_status(api, run_id, ("done", "aborted", "failed"), timeout_s=60)
    assert run["status"] == "aborted"
    assert run["config"]["trajectory"]["frequency_hz"] == 1.5
    page.get_by_text(re.compile(r"State:\s*tripped")).wait_for()
    shot(page, "05_estop")
    page.get_by_role("button", name="Reset").click()
    page.get_by_text(re.compile(r"State:\s*idle")).wait_for()
    assert api.get("/api/health").json()["controller"]["state"] == "idle"

    # valve test: verdict and pressure response
    page.get_by_role("tab", name="Valve Test").click()
    page.get_by_role("button", name="Start valve test").click()
    page.get_by_text(re.compile(r"PASS: muscle 1 inlet_a|FAIL: muscle 1 inlet_a")).wait_for()
    assert page.get_by_text("PASS: muscle 1 inlet_a").count() == 1
    page.get_by_text("Conductance within tolerance").wait_for()  # the valve's C fitted from the test's run
    assert page.get_by_text("nominal: valve_c × valve_c_scale[0]").count() == 1
    shot(page, "06_valve_test")

    # download the energy report of the run
    page.get_by_role("tab", name="Plotting").click()
    page.get_by_role("button", name="Refresh list").click()
    with page.expect_download() as dl:
        page.get_by_role("button", name="Download report (PDF)").click()
    path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(path)
    assert dl.value.suggested_filename == f"run{run_id}_report.pdf"
    assert path.read_bytes().startswith(b"%PDF")
    # a small stiffness sweep from the UI: curves and the calculated p_s in the table
    page.get_by_role("tab", name="Study").click()
    page.get_by_label("p_s from (Nm)").fill("20")
    page.get_by_label("p_s to (Nm)").fill("40")
    page.get_by_label("p_s step (Nm)").fill("10")
    page.get_by_role("button", name="Run stiffness sweep").click()
    page.get_by_text("least exergy at").wait_for(timeout=90_000)
    page.locator(".u-title", has_text="Inlet exergy per period").wait_for()
    shot(page, "07_study")
    # a new sweep clears the last one's curves as it starts (a cancelled sweep kept them under its words)
    page.get_by_role("button", name="Run stiffness sweep").click()
    page.get_by_text("Running 3 simulations...").wait_for()
    assert page.locator(".u-title", has_text="Inlet exergy per period").count() == 0
    page.get_by_text("least exergy at").wait_for(timeout=90_000)

    page.get_by_role("tab", name="Plotting").click()
    shot(page, "08_dashboard")
    api.close()


def test_rig_check_panel_walks_the_steps_and_stores_the_table(served: Served, page) -> None:
    """The Valve Test tab's Rig check folder on the simulated rig, in the operator's browser: the
    channels at rest, the simulated hand's swing after a confirmation, every valve step skipped
    (each a failure)."""
    page.get_by_text("Connected").wait_for()
    # the lease is this session's since the test above; taken again in case it lapsed (300 s) on a slow host
    assert page.request.post(served.url + "/api/lease", data={"force": True}).ok
    page.get_by_role("tab", name="Valve Test").click()
    page.get_by_text("Rig check", exact=True).click()
    outcome(page, "Start rig check", re.compile("pressure 1 \\(simulated\\)"), "Rig check")
    page.get_by_text(re.compile(r"Next \(2/10\)")).wait_for()
    page.get_by_role("button", name="Confirm and run this step").click()  # the swing
    page.get_by_text("encoder counts per revolution").wait_for()
    for k in range(3, 11):
        page.get_by_text(re.compile(rf"Next \({k}/10\)")).wait_for()
        page.get_by_role("button", name="Skip this step").click()
    page.get_by_text("FAIL: 8 of 14 checks failed").wait_for()
    shot(page, "09_rig_check")
    events = httpx.get(served.url + "/api/events", timeout=30.0).json()
    (table,) = [e for e in events if e["kind"] == "rig_check"]
    checks = {c["name"]: c for c in table["detail"]["checks"]}
    assert checks["encoder direction"]["pass"] and checks["pressure 2 (simulated)"]["pass"]
    assert checks["m1_inlet_a"]["detail"] == "skipped by the operator"


def test_identify_says_what_it_has_done_and_cancels(served: Served, page) -> None:
    """In the operator's browser, on a 6 s run: the progress line counts the fit's
    iterations and replays (a share of the iteration limit crept, then jumped from 7 % to 100 %);
    Cancel identification stops the fit, nothing identified, and is disabled again."""
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as op:
        fresh_service(op)  # the lease the token's, the rig idle
        run_id = op.post("/api/runs", json={"run": {"duration_s": 6.0}}).json()["id"]
        assert wait_status(op, run_id, ("done", "aborted", "failed"))["status"] == "done"
    assert page.request.post(served.url + "/api/lease", data={"force": True}).ok
    # the form turns editable, and the lines above it rewrap, on the dashboard's next refresh: a
    # click before that lands on a disabled or moving checkbox
    page.get_by_text("Ada, you have control").wait_for()
    page.get_by_role("tab", name="Model").click()
    page.get_by_text("Identify from runs", exact=True).click()
    page.get_by_label("Runs to fit", exact=True).fill(str(run_id))
    for key in ("m1_kg", "friction_nms", "force_scale", "polytropic_n"):
        page.get_by_label(key, exact=True).check()
    cancel = page.get_by_role("button", name="Cancel identification")
    expect(cancel).to_be_disabled()  # nothing to cancel yet
    page.get_by_role("button", name="Identify", exact=True).click()
    progress = page.get_by_text(re.compile(r"Identifying: iteration \d+ \(it stops on convergence, at most 30\), \d+ replays"))
    refused = page.get_by_text(re.compile(r"^Identify: (refused|failed|invalid input)"))
    progress.or_(refused).first.wait_for()
    assert not refused.count(), page.locator(".mantine-Notification-root").all_inner_texts()
    cancel.click()
    page.get_by_text(re.compile(r"Identification cancelled after \d+ replays .*: nothing identified\.")).wait_for()
    expect(cancel).to_be_disabled()
    expect(page.get_by_role("button", name="Use as model")).to_be_disabled()
    assert httpx.get(served.url + "/api/health", timeout=30.0).json()["web_activity"] is None
