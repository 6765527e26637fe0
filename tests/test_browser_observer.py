"""An observer beside the operator (two browser contexts = two logins) on the dashboard, in
headless Debian Chromium through the real `ppam serve`: nothing he does changes what another
browser shows, his controls are disabled and say why, a second login under the operator's name
asks to take the session over; the emergency stop is in reach on every tab and page, and on the
keyboard, at 1024x600."""

from __future__ import annotations

import re

import httpx
import pytest
from browser_session import TABS, VIEWPORT, after_status_refreshes, log_in, operator_and_observer
from playwright.sync_api import expect
from serve_process import Served

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def two(served: Served, browser):
    """Ada (the operator) and Bob (an observer), each in their own browser context."""
    with operator_and_observer(browser, served.url) as pages:
        yield pages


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
    api = httpx.Client(base_url=served.url, timeout=30.0)
    for page in (ada, bob):
        page.get_by_role("tab", name="Valve Test").click()
    verdict = ada.get_by_text(re.compile(r"^(No test yet\.|PASS|FAIL|Leak test)")).first.inner_text()

    # his controls look disabled, and say why in words beside them
    for name in ("Start valve test", "Leak test"):
        expect(bob.get_by_role("button", name=name, exact=True)).to_be_disabled()
        expect(ada.get_by_role("button", name=name, exact=True)).to_be_enabled()
    expect(bob.get_by_text("Ada has control — press Take control (top of the panel) to use these.").first).to_be_visible()
    assert ada.get_by_text("has control — press Take control").filter(visible=True).count() == 0
    # Take control is his to press, not hers: she has it
    expect(bob.get_by_role("button", name="Take control")).to_be_enabled()
    expect(ada.get_by_role("button", name="Take control")).to_be_disabled()

    # clicked anyway: nothing happens, in his view or in Ada's (an observer's refused test
    # overwrote the shared verdict with "Testing muscle 1 …")
    for name in ("Start valve test", "Leak test"):
        bob.get_by_role("button", name=name, exact=True).click(force=True)
    after_status_refreshes(api, ada, bob)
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
    api.close()


ESTOP_ON_TOP = """() => {
    const b = document.getElementById('ppam-estop').getBoundingClientRect();
    const hit = document.elementFromPoint(b.x + b.width / 2, b.y + b.height / 2);
    return b.top >= 0 && b.left >= 0 && b.bottom <= innerHeight && b.right <= innerWidth && !!hit && !!hit.closest('#ppam-estop');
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
