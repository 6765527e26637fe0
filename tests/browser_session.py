"""The headless Debian Chromium of the browser tests (Playwright, `executable_path`, never
`playwright install`) and the steps they share: log in, find a viser text input, press a button
and wait for its outcome or its refusal (`outcome`), screenshots.
With PPAM_TEST_SHOTS=1, a screenshot of each step goes to test-artifacts/ (gitignored)."""

from __future__ import annotations

import contextlib
import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import Browser, BrowserContext, Page, expect
from playwright.sync_api import Error as PlaywrightError
from serve_process import AUTH, TOKEN, Served, start_serve, stop_serve

CHROMIUM = Path("/usr/bin/chromium")
# The project's launch flags, and --disable-accelerated-2d-canvas: the dashboard's uPlot charts
# are then drawn by the renderer's own rasteriser instead of through SwiftShader's emulated GPU
# (an idle open dashboard: 54 % of a core instead of 72 %, measured).
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-accelerated-2d-canvas"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
expect.set_options(timeout=20_000)  # a loaded 2-core machine: waits, never timings
# Every page's actions and event waits (clicks, screenshots, downloads): seen on an overloaded
# host (4 workers and a busy core), a download took over 30 s to start and a chart over 50 s to
# settle for its screenshot. A bound for a hang, not a timing.
PAGE_TIMEOUT_MS = 60_000


# Headless Chromium draws WebGL on the CPU (SwiftShader): at 60 animation frames a second an open
# dashboard alone costs 1.7 cores of this 2-core machine (measured), which starves the rig loops
# and servers the tests are about. The tests' pages get their animation frames at 5 Hz: what the
# tests look at (text, controls, plots that change) does not depend on the frame rate; 0.4 cores.
FRAMES_AT_5_HZ = """(() => {
  const frame = window.requestAnimationFrame.bind(window);
  let queue = [], scheduled = false, handles = 0;
  window.requestAnimationFrame = (callback) => {
    const handle = ++handles;
    queue.push([handle, callback]);
    if (!scheduled) {
      scheduled = true;
      setTimeout(() => frame((t) => {
        const due = queue; queue = []; scheduled = false;
        for (const [, f] of due) f(t);
      }), 200);
    }
    return handle;
  };
  window.cancelAnimationFrame = (handle) => { queue = queue.filter(([h]) => h !== handle); };
})();"""


# SwiftShader's cost grows with the pixels it fills: a context draws at half the CSS resolution
# unless it asks for another (a quarter of the pixels; a run's dashboard cost the GPU process
# 19 % of a core instead of 28 %, and the three browser modules that keep it 15 % less CPU,
# measured). Layout, text, clicks and bounding boxes are in CSS pixels and do not change; a
# test that looks at device pixels (the workspace's PNG export) asks for 1.
DEVICE_SCALE_FACTOR = 0.5


class FiveHertzBrowser:
    """The launched Chromium, whose every context draws animation frames at 5 Hz, at
    DEVICE_SCALE_FACTOR unless told otherwise, and waits up to PAGE_TIMEOUT_MS."""

    def __init__(self, browser: Browser):
        self._browser = browser

    def new_context(self, **options: Any) -> BrowserContext:
        context = self._browser.new_context(**{"device_scale_factor": DEVICE_SCALE_FACTOR, **options})
        context.add_init_script(FRAMES_AT_5_HZ)
        context.set_default_timeout(PAGE_TIMEOUT_MS)
        return context

    def new_page(self, **options: Any) -> Page:
        return self.new_context(**options).new_page()

    def close(self) -> None:
        self._browser.close()


@contextlib.contextmanager
def chromium() -> Iterator[FiveHertzBrowser]:
    """The `browser` fixture of tests/conftest.py: one Chromium per browser-test module."""
    if not CHROMIUM.exists():
        pytest.fail("Debian chromium is missing: run scripts/system-deps.sh (make test does)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = FiveHertzBrowser(p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS))
        yield b
        b.close()


@contextlib.contextmanager
def served_and_chromium_at_its_own_rate(data_dir: Path) -> Iterator[tuple[Served, Browser]]:
    """The browser benchmarks' `ppam serve` of their own, and a Chromium whose animation frames
    run at the browser's own rate (the tests' 5 Hz would slow what a user sees)."""
    data_dir.mkdir()
    served = start_serve(data_dir)
    try:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            yield served, browser
            browser.close()
    finally:
        stop_serve(served)


def wait_config(api: httpx.Client, pred, timeout_s: float = 15.0) -> dict:
    """The service's configuration once `pred` holds for it, or as it is after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        cfg = api.get("/api/config").json()
        if pred(cfg) or time.monotonic() > deadline:
            return cfg
        time.sleep(0.2)


def shot(page, name: str) -> None:
    """A screenshot of this step, with PPAM_TEST_SHOTS=1 (each costs Chromium a full-page render
    and PNG encoding: `make test` takes none)."""
    if os.environ.get("PPAM_TEST_SHOTS") == "1":
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / f"{name}.png"))


def canvas_png(page, title: str, attempts: int = 5) -> bytes:
    """The pixels of the uPlot chart titled `title`. viser re-creates a chart's DOM when its data
    or layout changes, so the element found can be detached before its screenshot is taken (seen
    on a loaded machine): then it is found again."""
    heading = page.locator(".u-title", has_text=re.compile(f"^{re.escape(title)}$"))
    chart = page.locator(".uplot").filter(has=heading).first  # a locator: each use finds the element anew
    for _ in range(attempts - 1):
        try:
            return chart.screenshot()
        except PlaywrightError as exc:
            if "not attached" not in str(exc):
                raise
    return chart.screenshot()


def scroll_to_plot(page, title: str) -> None:
    """Scroll the uPlot chart whose title contains `title` into view. Found and scrolled in one
    evaluation in the page: viser re-creates a chart's DOM when its layout changes, so a located
    element can be detached between finding and scrolling."""
    page.wait_for_function("""title => {
        const e = [...document.querySelectorAll('.u-title')].find(x => x.textContent.includes(title));
        if (e) e.scrollIntoView({block: 'center'});
        return !!e;
    }""", arg=title)


# A laptop's screen: headless Chromium draws the 3D view in software, and at 1600x1000 its GPU
# process took 29 % of a core during a run against 21 % here. The workspace's layout test sets
# its own 1600x1000.
VIEWPORT = {"width": 1280, "height": 800}


def log_in(browser, url: str, name: str, viewport: dict | None = None):
    """A fresh browser context (its own cookie jar: a second login), logged in as `name`."""
    page = browser.new_context(viewport=viewport or VIEWPORT, accept_downloads=True).new_page()
    page.goto(url + "/login")
    page.get_by_label("Operator name").fill(name)
    page.get_by_label("Operator token").fill(TOKEN)
    page.get_by_role("button", name="Log in").click()
    page.get_by_text(re.compile(rf"^{name}(,|:)")).wait_for(timeout=90_000)  # this browser's own lease line
    return page


def free_the_lease(url: str) -> None:
    """The shared service as a module of two browsers expects it: nobody has control, nothing tripped."""
    with httpx.Client(base_url=url, headers=AUTH, timeout=30.0) as op:
        op.post("/api/lease", json={"force": True})
        op.post("/api/reset")
        op.delete("/api/lease")


@contextlib.contextmanager
def operator_and_observer(browser, url: str, operator: str = "Ada", observer: str = "Bob") -> Iterator[tuple[Page, Page]]:
    """Two logins in their own browser contexts: the operator, who has taken control, and an observer."""
    free_the_lease(url)
    ada = log_in(browser, url, operator)
    bob = log_in(browser, url, observer)
    ada.get_by_role("button", name="Take control").click()
    ada.get_by_text(f"{operator}, you have control").wait_for()
    bob.get_by_text(f"{observer}, you are an observer: {operator} has control").wait_for()
    yield ada, bob
    for page in (ada, bob):
        page.context.close()


def after_status_refreshes(api: httpx.Client, *pages: Page, count: int = 2) -> None:
    """Return once the dashboard has refreshed every browser's status line, banner and forms
    `count` times since the call (GET /api/health's dashboard_status_refreshes; one more, since the
    refresh under way at the call may have read the state before it) and each of `pages` has drawn
    two animation frames since. What a test finds unchanged then stayed so through those refreshes:
    a fixed sleep proves nothing on a host so loaded that no refresh ran during it."""
    def refreshes() -> int:
        return api.get("/api/health").json()["dashboard_status_refreshes"]

    target = refreshes() + count + 1
    deadline = time.monotonic() + PAGE_TIMEOUT_MS / 1000
    while refreshes() < target:
        assert time.monotonic() < deadline, f"the dashboard did not refresh {count} times in {PAGE_TIMEOUT_MS / 1000} s"
        time.sleep(0.1)
    for page in pages:
        page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


# The dashboard's tabs, in their order.
TABS = ("Control", "Model", "Trajectory", "Plotting", "Valve Test", "Study", "Series")


def text_input(page, label: str):
    """A viser text input by its label: the input in the label's row. (viser 1.1.1's text inputs
    carry a `for` that is not their input's id; the dashboard's page links them, so get_by_label
    finds them too once its script has run.)"""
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


# Text a page cuts off, in words: an element (a legend entry, a plot's title, a tab, a label) that
# its own box or a clipping ancestor cuts, or a legend that scrolls. Elements scrolled out of view
# (below the fold of a panel) are not cut: only what is on screen is looked at.
CUT_TEXT = """(selector) => {
  const cut = [];
  const clips = (s) => ['hidden', 'clip'].includes(s.overflowX) || ['hidden', 'clip'].includes(s.overflowY);
  const scrolls = (s) => ['auto', 'scroll'].includes(s.overflowX) || ['auto', 'scroll'].includes(s.overflowY);
  const inside = (r, b) => r.left >= b.left - 1 && r.right <= b.right + 1 && r.top >= b.top - 1 && r.bottom <= b.bottom + 1;
  for (const e of document.querySelectorAll(selector)) {
    const r = e.getBoundingClientRect();
    if (!e.textContent.trim() || r.width === 0 || r.height === 0) continue;
    if (!inside(r, {left: 0, top: 0, right: innerWidth, bottom: innerHeight})) continue;
    const own = getComputedStyle(e);
    if (clips(own) && (e.scrollWidth > e.clientWidth + 1 || e.scrollHeight > e.clientHeight + 1)) {
      cut.push(`${e.textContent.trim()} (cut by its own box)`);
      continue;
    }
    for (let a = e.parentElement; a && a !== document.body; a = a.parentElement) {
      const s = getComputedStyle(a);
      if (scrolls(s)) { if (!inside(r, a.getBoundingClientRect())) break; continue; }
      if (clips(s) && !inside(r, a.getBoundingClientRect())) {
        cut.push(`${e.textContent.trim()} (cut by its container)`);
        break;
      }
    }
  }
  for (const l of document.querySelectorAll('.u-legend')) {
    if (l.offsetParent && l.scrollHeight > l.clientHeight + 1) cut.push(`legend scrolls: ${l.textContent.trim().slice(0, 80)}`);
  }
  return cut;
}"""
LEGENDS_TITLES_TABS_LABELS = ".u-legend .u-series, .u-title, [role=tab] > span, label"
# The boxes of what is on screen (texts and plot canvases), the same at two looks `polling` ms
# apart: a tab's panel laid out, its plots resized (a resize lands an animation frame or two on).
LAYOUT_UNCHANGED = """(selector) => {
  const now = [...document.querySelectorAll(selector)].filter(e => e.offsetParent).map(e => {
    const r = e.getBoundingClientRect();
    return [r.x, r.y, r.width, r.height].map(Math.round).join(',');
  }).join(';');
  const same = window.__ppamLayout === now;
  window.__ppamLayout = now;
  return same && now !== '';
}"""


def wait_for_layout(page, polling_ms: float = 400) -> None:
    """Until the page's layout stops changing (two 5 Hz animation frames between the looks)."""
    page.evaluate("() => { window.__ppamLayout = null; }")
    page.wait_for_function(LAYOUT_UNCHANGED, arg=LEGENDS_TITLES_TABS_LABELS + ", canvas", polling=polling_ms)


def cut_text(page, selector: str = LEGENDS_TITLES_TABS_LABELS) -> list[str]:
    """What of `selector` the page shows cut off (empty: nothing)."""
    return page.evaluate(CUT_TEXT, selector)


# Text a uPlot chart cuts off: its axes' tick labels and axis labels are drawn into its canvas, so
# a label longer than its axis's room reaches the canvas's edge and is cut there. Ink (a pixel of
# some opacity) on the canvas's outermost row or column, outside the plot area (where only the
# axes draw), is such a label.
AXIS_TEXT_AT_EDGE = """() => {
  const cut = [];
  for (const chart of document.querySelectorAll('.uplot')) {
    const canvas = chart.querySelector('canvas'), over = chart.querySelector('.u-over');
    if (!chart.offsetParent || !canvas || !over || !canvas.width || !canvas.height) continue;
    const c = canvas.getBoundingClientRect(), o = over.getBoundingClientRect();
    const kx = canvas.width / c.width, ky = canvas.height / c.height, W = canvas.width, H = canvas.height;
    const plot = {left: (o.left - c.left) * kx, right: (o.right - c.left) * kx, top: (o.top - c.top) * ky,
                  bottom: (o.bottom - c.top) * ky};
    const px = canvas.getContext('2d').getImageData(0, 0, W, H).data;
    const ink = (x, y) => px[(y * W + x) * 4 + 3] > 96;
    const outside = (x, y) => x < plot.left - 1 || x > plot.right + 1 || y < plot.top - 1 || y > plot.bottom + 1;
    const edges = [];
    const column = (x, name) => { for (let y = 0; y < H; y++) if (ink(x, y) && outside(x, y)) return edges.push(name); };
    const row = (y, name) => { for (let x = 0; x < W; x++) if (ink(x, y) && outside(x, y)) return edges.push(name); };
    column(0, 'left'); column(W - 1, 'right'); row(0, 'top'); row(H - 1, 'bottom');
    if (edges.length) {
      const title = chart.querySelector('.u-title'), card = chart.closest('[aria-label]');
      const name = title ? title.textContent : card ? card.getAttribute('aria-label') : 'a plot';
      cut.push(`${name}: an axis's text at its ${edges.join(', ')} edge`);
    }
  }
  return cut;
}"""


def cut_axes(page) -> list[str]:
    """The uPlot charts on the page whose axis tick labels or axis labels are cut (empty: none)."""
    return page.evaluate(AXIS_TEXT_AT_EDGE)
