"""Two browsers on the dashboard at once (operator and observer, two contexts = two logins), in
headless Debian Chromium through the real `ppam serve`: each has its own form, only the lease
holder's edits are applied, each reviews the run it picked, Take control / Log out, the leak test
and calibration buttons, the trip banner, and Start refused during a sweep. (The observer's
controls: tests/test_browser_observer.py; the number fields: tests/test_browser_inputs.py; the
layout: tests/test_browser_layout.py.)"""

from __future__ import annotations

import json
import re

import httpx
import pytest
from browser_session import after_status_refreshes, operator_and_observer, outcome, shot, text_input, wait_config
from playwright.sync_api import Error as PlaywrightError
from playwright.sync_api import expect
from serve_process import AUTH, Served, wait_status

pytestmark = pytest.mark.browser


def audits(api: httpx.Client, action: str) -> list[dict]:
    return [e["detail"] for e in api.get("/api/events").json()
            if e["kind"] == "audit" and e["detail"].get("action") == action]


@pytest.fixture(scope="module")
def two(served: Served, browser):
    """Ada (the operator) and Bob (an observer), each in their own browser context."""
    with operator_and_observer(browser, served.url) as pages:
        yield pages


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
    after_status_refreshes(api, ada, bob, count=3)  # a second and more, past the debounce: nothing was applied late either
    assert api.get("/api/config").json()["trajectory"]["frequency_hz"] == applied

    # Ada's valid edits apply and Bob's form follows live; her rejected value reverts, the reason beside it
    ada_freq.fill("1.5")
    ada.get_by_label("Duration (s)", exact=True).fill("3")
    cfg = wait_config(api, lambda c: c["trajectory"]["frequency_hz"] == 1.5 and c["run"]["duration_s"] == 3)
    assert cfg["trajectory"]["frequency_hz"] == 1.5 and cfg["run"]["duration_s"] == 3
    expect(bob_freq).to_have_value("1.5")
    ada_freq.fill("9")
    # on a mismatch, expect() prints the reason the dashboard gave instead (one run of ~10 timed
    # out here on a loaded host, 20 Dec 2026, without saying what the field showed)
    expect(ada.get_by_text(re.compile(r"Not applied:\s*\S")).first).to_contain_text(
        re.compile(r"trajectory\.frequency_hz = 9.*\[0\.1, 4\]"))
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


def test_each_browser_reviews_and_downloads_the_stored_run_it_picked(served: Served, two, tmp_path) -> None:
    ada, bob = two
    api = httpx.Client(base_url=served.url, timeout=30.0)

    def finished_experiments() -> list[dict]:
        return [r for r in api.get("/api/runs").json() if r["status"] == "done" and not (r.get("summary") or {}).get("kind")]

    ada.get_by_role("tab", name="Control").click()
    while len(finished_experiments()) < 2:  # the first test's run is one
        ada.get_by_role("button", name="Start", exact=True).click()
        ada.get_by_text("Run started").first.wait_for()
        assert wait_status(api, api.get("/api/runs").json()[0]["id"], ("done", "aborted", "failed"),
                           timeout_s=60)["status"] == "done"
    newest, older = (r["id"] for r in finished_experiments()[:2])
    for page in (ada, bob):  # a finished run: each picker has it picked, with its link and energy
        page.get_by_role("tab", name="Plotting").click()
        try:
            page.get_by_role("link", name=f"Review run {newest} in the workspace").wait_for()
        except PlaywrightError:  # what the page showed instead (ci83, a very loaded host: not found)
            links = page.get_by_role("link", name=re.compile("^Review run")).all_inner_texts()
            picked = page.get_by_role("combobox", name="Run").input_value()
            raise AssertionError(f"{'Ada' if page is ada else 'Bob'}'s picker shows {picked!r}, links {links}, "
                                 f"controller {api.get('/api/health').json()['controller']}") from None
    bob.get_by_role("combobox", name="Run").click()
    bob.get_by_role("option", name=re.compile(rf"^run {older} · experiment · done")).click()
    bob.get_by_role("link", name=f"Review run {older} in the workspace").wait_for()
    bob.get_by_text(f"Run {older} (done), per period").wait_for()
    after_status_refreshes(api, ada, bob)  # Bob's pick reaches no other browser
    expect(ada.get_by_role("link", name=f"Review run {newest} in the workspace")).to_be_visible()
    expect(ada.get_by_role("combobox", name="Run")).to_have_value(re.compile(rf"^run {newest} · experiment · done"))
    for page, run_id in ((ada, newest), (bob, older)):  # and each downloads its own pick
        with page.expect_download() as dl:
            page.get_by_role("button", name="Download report (JSON)").click()
        assert dl.value.suggested_filename == f"run{run_id}_report.json"
    api.close()


def test_leak_test_and_calibration_buttons(served: Served, two) -> None:
    ada, _ = two
    ada.get_by_role("tab", name="Valve Test").click()
    ada.get_by_label("Hold closed (s)").fill("0.5")
    verdict = outcome(ada, "Leak test", re.compile(r"Leak test (PASS|FAIL): muscle 1"), "Leak test")
    assert "Leak test PASS: muscle 1" in verdict  # the simulated muscles are tight
    # the leak in physical units, and what was judged in words (the pressure's own fall is the air cooling)
    ada.get_by_text(re.compile(r"leak \d+\.\d{3} Std\.l/min at \d\.\d\d bar abs \(slope of P \(V/V0\)\^n [+-]\d")).wait_for()
    ada.get_by_text(re.compile(r"that fall is the temperature settling, not a leak")).wait_for()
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
    with httpx.Client(base_url=served.url, timeout=30.0) as api:
        after_status_refreshes(api, ada, bob, count=3)  # it stays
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
    ada.get_by_label("Frequencies (Hz)", exact=True).filter(visible=True).fill("1.5, 1.75, 2, 2.25")  # Series has one too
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
