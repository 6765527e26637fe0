"""The dashboard in headless Debian Chromium (Playwright), through the real `ppam serve`: log
in, a bad field refused by name and range, set the trajectory frequency, start a run, watch the
live plot move, e-stop it, reset, run a valve test, download the energy report. Then two
browsers (operator and observer, two contexts = two logins): each has its own form, only the
lease holder's edits are applied, Take control / Log out, the leak test and calibration
buttons, the trip banner, and Start refused during a sweep. One served process and one
Chromium for the module. Screenshots go to test-artifacts/ (gitignored)."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import expect
from serve_process import AUTH, TOKEN, Served, wait_status

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
expect.set_options(timeout=20_000)  # a loaded 2-core machine: waits, never timings


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.fail("Debian chromium is missing: run scripts/system-deps.sh (make test does)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def shot(page, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"))


def canvas_png(page, title: str) -> bytes:
    """The pixels of the uPlot chart titled `title`."""
    heading = page.locator(".u-title", has_text=re.compile(f"^{re.escape(title)}$"))
    return page.locator(".uplot").filter(has=heading).first.screenshot()


def test_operator_session_end_to_end(served: Served, op: httpx.Client, browser, tmp_path: Path) -> None:
    op.delete("/api/lease")  # the shared service in its starting state, the lease free for the browser's session
    api = httpx.Client(base_url=served.url, timeout=30.0)
    page = browser.new_page(viewport={"width": 1500, "height": 1100}, accept_downloads=True)
    page.set_default_timeout(60_000)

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

    # start; the live angle plot moves
    page.get_by_role("tab", name="Control").click()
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

    page.get_by_role("tab", name="Plotting").click()
    shot(page, "08_dashboard")
    page.close()
    api.close()


def test_rig_check_panel_walks_the_steps_and_stores_the_table(served: Served, browser) -> None:
    """The Valve Test tab's Rig check folder on the simulated rig: the channels at rest, the
    simulated hand's swing after a confirmation, every valve step skipped (each a failure)."""
    page = browser.new_page(viewport={"width": 1500, "height": 1100})
    page.set_default_timeout(30_000)
    page.goto(served.url + "/")
    page.get_by_label("Operator name").fill("Rita")
    page.get_by_label("Operator token").fill(TOKEN)
    page.get_by_role("button", name="Log in").click()
    page.get_by_text("Connected").wait_for()
    # a new browser session: take the control lease from the previous test's session
    assert page.request.post(served.url + "/api/lease", data={"force": True}).ok
    page.get_by_role("tab", name="Valve Test").click()
    page.get_by_text("Rig check", exact=True).click()
    page.get_by_role("button", name="Start rig check").click()
    page.get_by_text("pressure 1 (simulated)").wait_for()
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
    page.close()


# -- two browsers: one form each, only the lease holder's edits applied (issue 11) ---------------------------------
def log_in(browser, url: str, name: str):
    """A fresh browser context (its own cookie jar: a second login) at 1600x1000, logged in as `name`."""
    page = browser.new_context(viewport={"width": 1600, "height": 1000}, accept_downloads=True).new_page()
    page.set_default_timeout(30_000)
    page.goto(url + "/login")
    page.get_by_label("Operator name").fill(name)
    page.get_by_label("Operator token").fill(TOKEN)
    page.get_by_role("button", name="Log in").click()
    page.get_by_text(re.compile(rf"^{name}(,|:)")).wait_for(timeout=90_000)  # this browser's own lease line
    return page


def text_input(page, label: str):
    """A viser text input by its label. viser 1.1.1's text inputs carry a `for` that is not their
    input's id (numbers and check boxes are linked), so get_by_label cannot find them: the input in
    the label's row."""
    row = page.locator(".mantine-Flex-root").filter(has=page.locator("label", has_text=re.compile(f"^{re.escape(label)}$")))
    return row.last.locator("input")


def outcome(page, button: str, done: re.Pattern, title: str, timeout_ms: float = 60_000) -> str:
    """Press `button`, wait for `done` or a refusal notification titled `title`; a refusal fails the
    test with its reason. A watchdog trip (a tick starved of CPU on this shared machine: the rig went
    safe as it must) is reset and the procedure pressed once more."""
    for attempt in (1, 2):
        page.get_by_role("button", name=button).click()
        refusal = page.get_by_text(re.compile(rf"^{re.escape(title)}: (refused|failed|invalid input)"))
        page.get_by_text(done).or_(refusal).first.wait_for(timeout=timeout_ms)
        if not refusal.count():
            return page.get_by_text(done).first.inner_text()
        texts = page.locator(".mantine-Notification-root").all_inner_texts()
        if attempt == 1 and any("watchdog" in t for t in texts):
            print(f"{title}: watchdog trip on the loaded machine, reset and once more")
            page.get_by_role("button", name="Reset").click()
            page.get_by_text(re.compile(r"State:\s*idle")).wait_for()
            notes = page.locator(".mantine-Notification-root").filter(has_text=f"{title}: refused")
            while notes.count():
                notes.first.locator("button").click()
                expect(notes).to_have_count(max(0, notes.count() - 1))
            continue
        shot(page, f"refused_{title.replace(' ', '_')}")
        pytest.fail(f"{title} refused: {texts}")
    raise AssertionError("unreachable")


def audits(api: httpx.Client, action: str) -> list[dict]:
    return [e["detail"] for e in api.get("/api/events").json()
            if e["kind"] == "audit" and e["detail"].get("action") == action]


def wait_config(api: httpx.Client, pred, timeout_s: float = 15.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        cfg = api.get("/api/config").json()
        if pred(cfg) or time.monotonic() > deadline:
            return cfg
        time.sleep(0.2)


@pytest.fixture(scope="module")
def two(served: Served, browser):
    """Ada (the operator) and Bob (an observer), each in their own browser context."""
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as op:  # free the lease of earlier tests
        op.post("/api/lease", json={"force": True})
        op.post("/api/reset")
        op.delete("/api/lease")
    ada = log_in(browser, served.url, "Ada")
    bob = log_in(browser, served.url, "Bob")
    ada.get_by_role("button", name="Take control").click()
    ada.get_by_text("Ada, you have control").wait_for()
    bob.get_by_text("Bob, you are an observer: Ada has control").wait_for()
    yield ada, bob
    for page in (ada, bob):
        page.context.close()


def test_the_observers_typing_never_reaches_the_operators_form_or_the_run(served: Served, two) -> None:
    ada, bob = two
    api = httpx.Client(base_url=served.url, timeout=30.0)
    for page in (ada, bob):
        page.get_by_role("tab", name="Trajectory").click()
    bob_freq = bob.get_by_label("Frequency (Hz)", exact=True)
    ada_freq = ada.get_by_label("Frequency (Hz)", exact=True)
    expect(bob_freq).to_be_disabled()
    expect(ada_freq).to_be_enabled()
    applied = api.get("/api/config").json()["trajectory"]["frequency_hz"]

    # Bob's browser types 3 Hz anyway (the input re-enabled by hand, as in a race with a take-over)
    bob_freq.evaluate("el => { el.disabled = false; }")
    bob_freq.fill("3")
    bob.get_by_text(re.compile(r"Not applied:.*read-only: Ada has control")).wait_for()
    expect(bob_freq).to_have_value(f"{applied:g}")  # reverted to the applied value
    expect(ada_freq).to_have_value(f"{applied:g}")  # never in Ada's form
    time.sleep(1.5)  # past the debounce: nothing was applied late either
    assert api.get("/api/config").json()["trajectory"]["frequency_hz"] == applied

    # Ada's valid edits apply and Bob's form follows live; her rejected value reverts, the reason beside it
    ada_freq.fill("1.5")
    ada.get_by_label("Duration (s)", exact=True).fill("3")
    cfg = wait_config(api, lambda c: c["trajectory"]["frequency_hz"] == 1.5 and c["run"]["duration_s"] == 3)
    assert cfg["trajectory"]["frequency_hz"] == 1.5 and cfg["run"]["duration_s"] == 3
    expect(bob_freq).to_have_value("1.5")
    ada_freq.fill("9")
    ada.get_by_text(re.compile(r"Not applied:.*trajectory\.frequency_hz = 9.*\[0\.1, 4\]")).wait_for()
    expect(ada_freq).to_have_value("1.5")
    shot(ada, "10_operator_rejected_value")
    shot(bob, "11_observer_read_only")

    # the run uses Ada's applied configuration: not Bob's 3 Hz, not her refused 9 Hz
    ada.get_by_role("tab", name="Control").click()
    ada.get_by_role("button", name="Start", exact=True).click()
    ada.get_by_text("Run started").first.wait_for()
    run_id = api.get("/api/runs").json()[0]["id"]
    run = wait_status(api, run_id, ("done", "aborted", "failed"), timeout_s=60)
    assert run["status"] == "done"
    assert run["config"]["trajectory"]["frequency_hz"] == 1.5 and run["config"]["run"]["duration_s"] == 3
    starts = [e["detail"] for e in run["events"] if e["kind"] == "audit" and e["detail"]["action"] == "start_run"]
    assert starts and starts[0]["who"] == "Ada" and starts[0]["session"].startswith("session-")
    changes = audits(api, "config_patch")
    assert changes and {c["who"] for c in changes[-2:]} == {"Ada"}  # no entry by Bob, none as session-…
    ada.get_by_text(re.compile(r"operator Ada")).first.wait_for()  # the state line names the holder
    api.close()


def test_leak_test_and_calibration_buttons(served: Served, two) -> None:
    ada, _ = two
    ada.get_by_role("tab", name="Valve Test").click()
    ada.get_by_label("Hold closed (s)").fill("0.5")
    verdict = outcome(ada, "Leak test", re.compile(r"Leak test (PASS|FAIL): muscle 1"), "Leak test")
    assert "Leak test PASS: muscle 1" in verdict  # the simulated muscles are tight
    ada.get_by_text(re.compile(r"pressure slope of P \(V/V0\)\^n [+-]\d")).wait_for()
    shot(ada, "12_leak_test")

    text_input(ada, "Known pressures (bar abs)").fill("1.5, 2.5, 3.5")
    outcome(ada, "Run calibration", re.compile(r"Stored fit \("), "Calibration")
    stored = json.loads((served.data_dir / "calibration.json").read_text())
    for channel in ("muscle1", "muscle2"):
        cal = stored["channels"][channel]["calibration"]
        # the simulated sensor: 0.25 V + 0.7 V per bar abs (hardware/sim_rig.py SensorModel) plus 2 mV noise
        assert abs(cal["offset_v"] - 0.25) < 0.02 and abs(cal["sensitivity_v_per_bar"] - 0.7) < 0.01
    ada.get_by_role("row", name=re.compile(r"muscle1 0\.2\d{3} 0\.(69|70)\d{2}")).wait_for()  # the panel shows it


def test_a_trip_shows_a_red_banner_with_cause_and_time_until_reset(served: Served, two) -> None:
    ada, bob = two
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as token:
        assert token.post("/api/estop").status_code == 200
    for page in (ada, bob):
        banner = page.get_by_role("alert").filter(has_text="TRIPPED: estop, by api-token")
        banner.wait_for()
        expect(banner).to_contain_text(re.compile(r"at \d{4}-\d\d-\d\d \d\d:\d\d:\d\d"))
    time.sleep(2.0)  # it stays (several status refreshes)
    expect(bob.get_by_role("alert").filter(has_text="TRIPPED")).to_be_visible()
    shot(bob, "13_trip_banner")
    ada.get_by_role("button", name="Reset").click()
    for page in (ada, bob):
        expect(page.get_by_role("alert").filter(has_text="TRIPPED")).to_have_count(0)


def test_start_is_refused_while_a_sweep_runs_and_the_sweep_cancels(served: Served, two) -> None:
    ada, _ = two
    api = httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0)
    runs_before = len(api.get("/api/runs").json())
    # 60 s per simulation: a sweep (minutes of compute) that cannot end by itself before Cancel,
    # however slow the browser steps are on a loaded host
    ada.get_by_role("tab", name="Trajectory").click()
    ada.get_by_label("Duration (s)", exact=True).fill("60")
    assert wait_config(api, lambda c: c["run"]["duration_s"] == 60)["run"]["duration_s"] == 60
    ada.get_by_role("tab", name="Study").click()
    text_input(ada, "Frequencies (Hz)").fill("1.5, 1.75, 2, 2.25")
    ada.get_by_label("p_s from (Nm)").fill("6")
    ada.get_by_label("p_s to (Nm)").fill("52")
    ada.get_by_label("p_s step (Nm)").fill("1")
    ada.get_by_role("button", name="Run stiffness sweep").click()
    ada.get_by_text("Running 188 simulations...").wait_for()
    ada.get_by_role("tab", name="Control").click()
    ada.get_by_role("button", name="Start", exact=True).click()
    ada.get_by_text(re.compile(r"a stiffness sweep started by Ada at \d\d:\d\d:\d\d is running")).first.wait_for()
    activity = api.get("/api/health").json()["web_activity"]
    assert activity["what"] == "stiffness sweep" and activity["who"] == "Ada"
    ada.get_by_text(re.compile(r"stiffness sweep running \(Ada\)")).wait_for()  # in the state line
    shot(ada, "14_start_refused_during_sweep")
    ada.get_by_role("tab", name="Study").click()
    ada.get_by_role("button", name="Cancel sweep").click()
    ada.get_by_text(re.compile(r"Sweep cancelled after \d+ of 188 simulations")).wait_for(timeout=60_000)
    assert len(api.get("/api/runs").json()) == runs_before
    assert api.get("/api/health").json()["web_activity"] is None
    api.close()


def test_take_control_confirms_tells_the_previous_holder_and_log_out_releases(served: Served, two) -> None:
    ada, bob = two
    api = httpx.Client(base_url=served.url, timeout=30.0)
    bob.get_by_role("button", name="Take control").click()
    bob.get_by_text(re.compile(r"Ada has control \(for another \d+ s")).wait_for()
    bob.get_by_role("button", name="Yes, take control").click()
    bob.get_by_text("Bob, you have control").wait_for()
    ada.get_by_text(re.compile(r"Bob took control at \d\d:\d\d:\d\d")).wait_for()
    ada.get_by_text("Ada, you are an observer: Bob has control").wait_for()
    ada.get_by_role("tab", name="Trajectory").click()
    expect(ada.get_by_label("Frequency (Hz)", exact=True)).to_be_disabled()
    assert api.get("/api/lease").json()["holder"] == "Bob"
    takeover = audits(api, "lease_takeover")[-1]
    assert takeover["who"] == "Bob" and takeover["previous_holder"] == "Ada"

    bob.get_by_role("button", name="Log out").click()
    bob.get_by_role("link", name="Log in again").wait_for()
    assert api.get("/api/lease").json()["holder"] is None
    assert audits(api, "logout")[-1]["who"] == "Bob"
    ada.get_by_text("Ada: nobody has control; your first change takes it.").wait_for()
    expect(ada.get_by_label("Frequency (Hz)", exact=True)).to_be_enabled()
    bob.goto(served.url + "/")
    assert bob.url.endswith("/login")  # the session is over
    api.close()
