"""Two browsers on the dashboard at once (operator and observer, two contexts = two logins), in
headless Debian Chromium through the real `ppam serve`: each has its own form, only the lease
holder's edits are applied, Take control / Log out, the leak test and calibration buttons, the
trip banner, and Start refused during a sweep (issue 11)."""

from __future__ import annotations

import json
import re
import time

import httpx
import pytest
from browser_session import VIEWPORT, cut_text, log_in, outcome, shot, text_input
from playwright.sync_api import Error as PlaywrightError
from playwright.sync_api import expect
from serve_process import AUTH, Served, wait_status

pytestmark = pytest.mark.browser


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


# (typed, what the field says under it; None: a number, applied)
TYPED = (("4e", "not a number: 4e"), ("1.7x", "not a number: 1.7x"), ("", "empty: type a number"),
         ("abc", "not a number: abc"), ("nan", "not a number: nan"), ("inf", "not a number: inf"),
         (" 5 ", None), ("1e3", None))


def test_a_number_field_applies_its_whole_text_or_nothing(served: Served, two) -> None:
    """A live gain, a trajectory field and a sweep field: a text that is not entirely a number is
    never applied (viser's own number input applied 4 for "4e" and 1.7 for "1.7x"); the field keeps
    it with the reason under it, and an action that reads the field is refused naming it."""
    ada, _ = two
    api = httpx.Client(base_url=served.url, timeout=30.0)
    start = api.get("/api/config").json()
    tabs = {"kp (1/s^2)": "Control", "Duration (s)": "Trajectory", "p_s from (Nm)": "Study"}
    fields = {}
    for label, tab in tabs.items():
        ada.get_by_role("tab", name=tab).click()
        fields[label] = ada.get_by_label(label, exact=True)
        fields[label].wait_for()
    read = {"kp (1/s^2)": lambda c: c["controller"]["kp"], "Duration (s)": lambda c: c["run"]["duration_s"]}
    applied = {label: get(start) for label, get in read.items()}
    for label, tab in tabs.items():  # each field through every text, on its own tab
        ada.get_by_role("tab", name=tab).click()
        for typed, reason in TYPED:
            fields[label].fill(typed)
            if reason is None:  # applied (or refused by its range) and shown as the number applied
                shown = {"kp (1/s^2)": "1000" if typed == "1e3" else "5", "Duration (s)": "5", "p_s from (Nm)": typed}
                expect(fields[label]).to_have_value(shown[label])
                if typed == "1e3" and label == "Duration (s)":  # its range (at most 600 s) refuses 1000 s: reverted
                    ada.get_by_text(re.compile(r"Not applied: run\.duration_s = 1000")).filter(visible=True).wait_for()
            else:
                message = ada.get_by_text(f"Not applied: {reason}", exact=True).filter(visible=True)
                expect(message).to_be_visible()
                expect(fields[label]).to_have_value(typed)  # the user's text stays until corrected
                field_box, message_box = fields[label].bounding_box(), message.bounding_box()
                assert 0 <= message_box["y"] - (field_box["y"] + field_box["height"]) < 40  # right under it
            if label in read:  # an applied number was written back to its field after its apply
                expected = applied[label] if reason is not None else (1000.0 if typed == "1e3" and label == "kp (1/s^2)"
                                                                      else 5.0)
                assert read[label](api.get("/api/config").json()) == expected, (label, typed)
                applied[label] = expected

    # an action reading a field whose text is not a number is refused, naming it; nothing starts
    runs = len(api.get("/api/runs").json())
    ada.get_by_role("tab", name="Trajectory").click()
    fields["Duration (s)"].fill("3s")
    ada.get_by_text("Not applied: not a number: 3s", exact=True).wait_for()
    ada.get_by_role("tab", name="Control").click()
    ada.get_by_role("button", name="Start", exact=True).click()
    ada.get_by_text("Duration (s): not a number: 3s").first.wait_for()
    ada.get_by_role("tab", name="Study").click()
    fields["p_s from (Nm)"].fill("4e")
    ada.get_by_role("button", name="Run stiffness sweep").click()
    ada.get_by_text("p_s from (Nm): not a number: 4e").first.wait_for()
    assert len(api.get("/api/runs").json()) == runs and api.get("/api/health").json()["web_activity"] is None
    fields["p_s from (Nm)"].fill("6")
    ada.get_by_role("tab", name="Trajectory").click()
    fields["Duration (s)"].fill("3")
    ada.get_by_role("tab", name="Control").click()
    fields["kp (1/s^2)"].fill(f"{start['controller']['kp']:g}")
    cfg = wait_config(api, lambda c: c["run"]["duration_s"] == 3 and c["controller"]["kp"] == start["controller"]["kp"])
    assert cfg["run"]["duration_s"] == 3
    api.close()


TABS = ("Control", "Model", "Trajectory", "Plotting", "Valve Test", "Study", "Series")
# the observer's own inputs: the period calculator and the run history's picker change nothing shared
OBSERVER_MAY_USE = {"Free-oscillation period (s)", "Run"}
CONTROLLING_BUTTONS = {"Control": ("Start", "Stop", "Reset"),
                       "Model": ("Identify", "Cancel identification", "Use as model"),
                       "Valve Test": ("Start valve test", "Leak test", "Run calibration", "Start rig check",
                                      "Confirm and run this step", "Skip this step"),
                       "Study": ("Run stiffness sweep", "Cancel sweep"),
                       "Series": ("Start series", "Cancel series", "Resume series")}
FOLDED = {"Model": "Identify from runs", "Valve Test": "Rig check"}


def test_an_observer_disturbs_no_one_and_reads_who_has_control(served: Served, two, browser) -> None:
    ada, bob = two
    for page in (ada, bob):
        page.get_by_role("tab", name="Valve Test").click()
    verdict = ada.get_by_text(re.compile(r"^(No test yet\.|PASS|FAIL|Leak test)")).first.inner_text()

    # his controls look disabled, and say why in words beside them
    for name in ("Start valve test", "Leak test"):
        expect(bob.get_by_role("button", name=name, exact=True)).to_be_disabled()
        expect(ada.get_by_role("button", name=name, exact=True)).to_be_enabled()
    expect(bob.get_by_text("Ada has control — press Take control (top of the panel) to use these.").first).to_be_visible()
    assert ada.get_by_text("has control — press Take control").filter(visible=True).count() == 0

    # clicked anyway: nothing happens, in his view or in Ada's (an observer's refused test
    # overwrote the shared verdict with "Testing muscle 1 …")
    for name in ("Start valve test", "Leak test"):
        bob.get_by_role("button", name=name, exact=True).click(force=True)
    time.sleep(1.0)  # several status refreshes
    assert ada.get_by_text(re.compile(r"^(No test yet\.|PASS|FAIL|Leak test)")).first.inner_text() == verdict
    assert ada.get_by_text("Testing muscle").count() == 0 and bob.get_by_text("Testing muscle").count() == 0
    for page in (ada, bob):  # no message sends a person to the HTTP API
        assert "/api/" not in page.locator("body").inner_text()

    # every field of every tab is disabled for him (the Control tab's duration was missed: one key in two tabs)
    ada.get_by_role("tab", name="Trajectory").click()
    ada.get_by_label("Duration (s)", exact=True).fill("4")
    for tab in TABS:
        bob.get_by_role("tab", name=tab).click()
        enabled = bob.evaluate("""() => [...document.querySelectorAll('[role=tabpanel]:not([style*="display: none"]) input')]
            .filter(i => !i.disabled && i.type !== 'hidden' && i.offsetParent !== null)
            .map(i => { const l = document.querySelector(`label[for="${i.id}"]`) || i.closest('.mantine-Flex-root');
                        return (l ? l.textContent : i.getAttribute('aria-label') || i.id).trim(); })""")
        assert set(enabled) <= OBSERVER_MAY_USE, (tab, enabled)
    bob.get_by_role("tab", name="Control").click()
    expect(bob.get_by_label("Acquisition time (s)", exact=True)).to_have_value("4")  # and it follows the applied value
    for tab, names in CONTROLLING_BUTTONS.items():  # and every button of a controlling action
        for page in (ada, bob):
            page.get_by_role("tab", name=tab).click()
        if tab in FOLDED:  # its folder opened in his browser
            bob.get_by_text(FOLDED[tab], exact=True).click()
        for name in names:
            expect(bob.get_by_role("button", name=name, exact=True)).to_be_disabled()
    ada.get_by_role("tab", name="Study").click()
    expect(ada.get_by_role("button", name="Run stiffness sweep")).to_be_enabled()
    expect(ada.get_by_role("button", name="Cancel sweep")).to_be_disabled()  # nothing to cancel

    # Ada logging in again in a new browser is asked whether to take her session over, not made her own observer
    again = log_in(browser, served.url, "Ada")
    again.get_by_text("You have control in another browser").wait_for()
    again.get_by_role("button", name="Take over here").click()
    again.get_by_text("Ada, you have control").wait_for()
    ada.get_by_text("Ada, you are an observer: Ada has control in another browser").wait_for()
    again.context.close()
    ada.get_by_role("button", name="Take control").click()
    ada.get_by_role("button", name="Yes, take control").click()
    ada.get_by_text("Ada, you have control").wait_for()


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
    time.sleep(1.0)  # several status refreshes: Bob's pick reaches no other browser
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
    time.sleep(2.0)  # it stays (several status refreshes)
    expect(bob.get_by_role("alert").filter(has_text="TRIPPED")).to_be_visible()
    shot(bob, "13_trip_banner")
    ada.get_by_role("button", name="Reset").click()
    for page in (ada, bob):
        expect(page.get_by_role("alert").filter(has_text="TRIPPED")).to_have_count(0)


ESTOP_ON_TOP = """() => {
    const b = document.getElementById('ppam-estop').getBoundingClientRect();
    const hit = document.elementFromPoint(b.x + b.width / 2, b.y + b.height / 2);
    return b.top >= 0 && b.left >= 0 && b.bottom <= innerHeight && b.right <= innerWidth && !!hit && !!hit.closest('#ppam-estop');
}"""
# the numbers of the labels on screen that the page breaks across two lines ("red disc A (1." / "250 kg)")
NUMBERS_BROKEN = """() => {
  const broken = [];
  for (const label of document.querySelectorAll('label')) {
    if (!label.offsetParent) continue;
    const text = label.textContent;
    for (const m of text.matchAll(/\\d+\\.\\d+/g)) {
      const range = document.createRange(), tops = new Set();
      let at = 0;
      for (const node of [...label.childNodes].filter(n => n.nodeType === 3)) {
        const end = at + node.length;
        for (let i = Math.max(m.index, at); i < Math.min(m.index + m[0].length, end); i++) {
          range.setStart(node, i - at); range.setEnd(node, i - at + 1);
          tops.add(Math.round(range.getBoundingClientRect().top));
        }
        at = end;
      }
      if (tops.size > 1) broken.push(`${text}: ${m[0]}`);
    }
  }
  return broken;
}"""
SCROLL_EVERYTHING_DOWN = """() => { for (const e of document.querySelectorAll('*'))
    if (e.scrollHeight > e.clientHeight + 1) e.scrollTop = e.scrollHeight; window.scrollTo(0, document.body.scrollHeight); }"""


def test_the_emergency_stop_is_in_reach_at_1024x600_on_every_tab_and_page_and_on_the_keyboard(served: Served, two) -> None:
    ada, bob = two
    bob.set_viewport_size({"width": 1024, "height": 600})
    try:
        for tab in TABS:  # each tab scrolled to its end: the button stays on screen, on top of everything
            bob.get_by_role("tab", name=tab).click()
            bob.evaluate(SCROLL_EVERYTHING_DOWN)
            assert bob.evaluate(ESTOP_ON_TOP), tab
        tabs = bob.evaluate("""() => [...document.querySelectorAll('[role=tablist] > [role=tab]')].map(t => {
            const r = t.getBoundingClientRect(), label = t.firstElementChild;
            return {top: r.top, right: r.right, clipped: label.scrollWidth > label.clientWidth + 1}; })""")
        assert len({round(t["top"]) for t in tabs}) == 1 and not any(t["clipped"] for t in tabs), tabs  # one row
        workspace = bob.context.new_page()
        workspace.goto(served.url + "/workspace")
        workspace.get_by_role("button", name="EMERGENCY STOP").wait_for()
        workspace.evaluate(SCROLL_EVERYTHING_DOWN)
        assert workspace.evaluate(ESTOP_ON_TOP)
        workspace.close()

        # the keyboard, wherever the focus is: here in a field of the Model tab
        bob.get_by_role("tab", name="Model").click()
        bob.get_by_label("Free-oscillation period (s)", exact=True).focus()
        bob.keyboard.press("Control+Shift+E")
        for page in (ada, bob):
            page.get_by_role("alert").filter(has_text="TRIPPED: estop, by Bob").wait_for()
        expect(bob.get_by_label("Free-oscillation period (s)", exact=True)).to_have_value("1.28")  # nothing typed
        ada.get_by_role("button", name="Reset").click()
        expect(ada.get_by_role("alert").filter(has_text="TRIPPED")).to_have_count(0)
    finally:
        bob.set_viewport_size(VIEWPORT)


def test_the_dashboard_uses_the_screen_and_cuts_no_text_at_1366x768_and_1920x1080(two) -> None:
    """The panel (its plots) grows with the viewport; no legend entry, title, tab or label is cut;
    the tabs sit on one row. (The plots stayed 345 px wide at 1920, "Study" wrapped to a second row.)"""
    ada, _ = two
    widths = {}
    try:
        for width, height in ((1366, 768), (1920, 1080)):
            ada.set_viewport_size({"width": width, "height": height})
            for tab in TABS:
                ada.get_by_role("tab", name=tab).click()
                ada.evaluate("() => new Promise(r => setTimeout(r, 1000))")  # its layout, a few (5 Hz) frames on
                assert cut_text(ada) == [], (width, tab)
                assert ada.evaluate(NUMBERS_BROKEN) == [], (width, tab)
                tops = ada.evaluate("() => [...document.querySelectorAll('[role=tablist] > [role=tab]')]"
                                    ".map(t => Math.round(t.getBoundingClientRect().top))")
                assert len(set(tops)) == 1, (width, tops)
            ada.get_by_role("tab", name="Plotting").click()
            # the plots follow their panel's width a few animation frames later (5 Hz in these tests)
            ada.wait_for_function("""w => [...document.querySelectorAll('.u-title')]
                .some(t => t.textContent === 'Angle' && t.offsetParent && t.closest('.uplot').offsetWidth > w)""",
                                  arg=0.25 * width)
            widths[width] = ada.evaluate("() => Math.max(...[...document.querySelectorAll('.u-title')]"
                                         ".filter(t => t.textContent === 'Angle' && t.offsetParent)"
                                         ".map(t => t.closest('.uplot').getBoundingClientRect().width))")
        assert widths[1920] >= 0.3 * 1920 and widths[1920] > 1.2 * widths[1366], widths
    finally:
        ada.set_viewport_size(VIEWPORT)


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
