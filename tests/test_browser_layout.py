"""The dashboard's layout in headless Debian Chromium through the real `ppam serve`: at 1366x768
and 1920x1080 the plots grow with the viewport, the tabs sit on one row, and no legend entry,
title, tab, label, axis label or tick label is cut, nor a number broken across two lines."""

from __future__ import annotations

import re

import httpx
import pytest
from browser_session import TABS, VIEWPORT, cut_axes, cut_text, log_in, outcome, wait_for_layout
from serve_process import AUTH, Served, fresh_service, wait_status

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def ada(served: Served, browser):
    """The operator, with control, after a run: the live plots show its last 10 s (their ticks and
    labels are the data's, not an empty plot's)."""
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as op:
        fresh_service(op)
        run_id = op.post("/api/runs", json={"run": {"duration_s": 2.0}, "energy": {"start_s": 0.5}}).json()["id"]
        assert wait_status(op, run_id, ("done", "aborted", "failed"))["status"] == "done"
        op.delete("/api/lease")
    page = log_in(browser, served.url, "Ada")
    page.get_by_role("button", name="Take control").click()
    page.get_by_text("Ada, you have control").wait_for()
    yield page
    page.context.close()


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
# the notifications on screen whose box the EMERGENCY STOP's overlaps
NOTIFICATIONS_UNDER_THE_ESTOP = """() => {
  const b = document.getElementById('ppam-estop').getBoundingClientRect();
  return [...document.querySelectorAll('.mantine-Notification-root')].map(n => [n, n.getBoundingClientRect()])
    .filter(([, r]) => r.width && r.left < b.right && r.right > b.left && r.top < b.bottom && r.bottom > b.top)
    .map(([n]) => n.textContent);
}"""


def test_the_dashboard_uses_the_screen_and_cuts_no_text_at_1366x768_and_1920x1080(ada) -> None:
    """The panel (its plots) grows with the viewport; no legend entry, title, tab, label, axis label
    or tick label is cut; the tabs sit on one row. (The plots stayed 345 px wide at 1920, "Study"
    wrapped to a second row; the trajectory preview and the valve test's pressure response cut
    their top tick's label at the canvas's edge.)"""
    ada.get_by_role("tab", name="Valve Test").click()  # its pressure response drawn
    outcome(ada, "Start valve test", re.compile(r"(PASS|FAIL): muscle 1 inlet_a"), "Valve test")
    # its notification stands clear of the EMERGENCY STOP (both at the top left: the button hid its title)
    assert ada.evaluate(NOTIFICATIONS_UNDER_THE_ESTOP) == [], "a notification under the EMERGENCY STOP"
    widths = {}
    try:
        for width, height in ((1366, 768), (1920, 1080)):
            ada.set_viewport_size({"width": width, "height": height})
            for tab in TABS:
                ada.get_by_role("tab", name=tab).click()
                wait_for_layout(ada)
                assert cut_text(ada) == [], (width, tab)
                assert cut_axes(ada) == [], (width, tab)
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
        print(f"the Angle plot's width in px by viewport width: {widths}")
        assert widths[1920] >= 0.3 * 1920 and widths[1920] > 1.2 * widths[1366], widths
    finally:
        ada.set_viewport_size(VIEWPORT)
