"""The plot workspace in headless Debian Chromium (Playwright) through the real `ppam serve`:
opened from the dashboard's Plotting tab in the middle of a run, it shows the last 10 s at once
in plots that cover at least half of a 1600x1000 screen; pause, scroll back, events on the time
axis, PNG export; then the review of stored runs, an overlay of two runs, the comparison with
the simulation and the downloads of every format."""

from __future__ import annotations

import json
import re
import struct
import time
from pathlib import Path

import httpx
import pytest
from browser_session import cut_axes, cut_text, shot, wait_for_layout
from playwright.sync_api import expect
from serve_process import AUTH, TOKEN, Served, fresh_service, wait_status

pytestmark = pytest.mark.browser
VIEWPORT = {"width": 1600, "height": 1000}
LIVE_RUN = {"run": {"duration_s": 60.0}, "energy": {"start_s": 2.0}, "controller": {"sample_time_s": 0.004}}
SHORT_RUN = {"run": {"duration_s": 2.0}, "energy": {"start_s": 0.5}, "controller": {"sample_time_s": 0.004, "kp": 250.0}}


@pytest.fixture(scope="module")
def operator(served: Served) -> httpx.Client:
    """The operator of the worker's shared `ppam serve`, from its starting state."""
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as c:
        fresh_service(c)
        yield c


@pytest.fixture(scope="module")
def page(served: Served, browser):  # noqa: F811
    # device pixels = CSS pixels: the PNG export is at the device pixel ratio
    context = browser.new_context(viewport=VIEWPORT, accept_downloads=True, device_scale_factor=1)
    pg = context.new_page()
    pg.goto(served.url + "/login")
    pg.get_by_label("Operator name").fill("Wes")
    pg.get_by_label("Operator token").fill(TOKEN)
    pg.get_by_role("button", name="Log in").click()
    pg.get_by_role("button", name="EMERGENCY STOP").wait_for()
    yield pg
    context.close()


@pytest.fixture(scope="module")
def live_run(operator: httpx.Client) -> dict:
    run_id = operator.post("/api/runs", json=LIVE_RUN).json()["id"]
    assert wait_status(operator, run_id, ("running",))["status"] == "running"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # 11 s into the run: more than the 10 s a plot shows
        w = operator.get("/api/telemetry/window").json()
        if w["run_id"] == run_id and w["t_s"] and w["t_s"][-1] >= 11.0:
            break
        time.sleep(0.2)
    return {"id": run_id}


def shown(article) -> tuple[float, float, int]:
    return (float(article.get_attribute("data-shown-from-s") or "nan"),
            float(article.get_attribute("data-shown-to-s") or "nan"), int(article.get_attribute("data-points") or 0))


def wait_until(predicate, timeout_s: float = 20.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def png_size(data: bytes) -> tuple[int, int]:
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    return struct.unpack(">II", data[16:24])


def test_the_plotting_tab_links_to_the_workspace(page, served: Served) -> None:
    page.get_by_role("tab", name="Plotting").click()
    link = page.get_by_role("link", name="Open the plot workspace")
    link.click()
    page.wait_for_url(served.url + "/workspace")
    page.get_by_role("region", name="Plots").get_by_role("article").first.wait_for()


def test_workspace_opened_mid_run_shows_the_last_10_s_in_plots_covering_half_the_screen(
        page, live_run, operator, served: Served, tmp_path: Path) -> None:
    t0 = time.monotonic()
    page.goto(served.url + "/workspace")  # where the Plotting tab's link leads (test above)
    page.get_by_role("status", name="Run status").filter(has_text=f"Live: run {live_run['id']}").wait_for()
    plots = page.get_by_role("article")
    first = plots.first
    wait_until(lambda: shown(first)[2] > 0, what="live data in plot 1")
    print(f"workspace showing live data {time.monotonic() - t0:.2f} s after the click")

    area = sum(b["width"] * b["height"] for b in (c.bounding_box() for c in plots.locator("canvas").all()) if b)
    screen = VIEWPORT["width"] * VIEWPORT["height"]
    print(f"plot area {area / screen:.0%} of the 1600x1000 viewport")
    assert plots.count() == 4 and area >= 0.5 * screen
    start, end, points = shown(first)
    assert end - start >= 9.0 and points >= 9 * 40, (start, end, points)  # ~50 Hz telemetry
    shot(page, "workspace_live")

    # a gain change mid-run is marked on the time axis and listed
    assert operator.post("/api/gains", json={"kp": 350.0, "kd": 40.0, "ki": 0.0}).status_code == 200
    page.get_by_role("listitem").filter(has_text="gain change: gains changed to kp 350").wait_for()
    # an event the time axis does not mark reads as its text alone ("other: run started" said nothing)
    expect(page.get_by_role("listitem").filter(has_text=re.compile(r"· run started: \d+ ticks"))).to_have_count(1)
    assert page.get_by_role("listitem").filter(has_text="other:").count() == 0

    # pause: the view stops following while the run goes on; scroll back; resume
    page.get_by_role("button", name="Pause").click()
    page.get_by_role("button", name="Resume").wait_for()
    paused_start, paused_end, _ = shown(first)
    status = page.get_by_role("status", name="Run status")

    def live_t_s() -> float:  # the newest sample this page has received and drawn, from its status line
        found = re.search(r"t = (\d+\.\d+) s", status.inner_text())
        return float(found.group(1)) if found else float("nan")

    # the page goes on receiving and drawing the run for 1.5 s more, while the view stays put
    wait_until(lambda: live_t_s() >= paused_end + 1.5, what="the run going on while paused")
    assert shown(first)[1] == paused_end
    page.get_by_role("button", name="Pan left").click()
    page.get_by_role("button", name="Pan left").click()
    wait_until(lambda: shown(first)[0] < paused_start, what="scrolled back")
    page.get_by_role("button", name="Resume").click()
    wait_until(lambda: shown(first)[1] > paused_end, what="following again")

    with page.expect_download() as dl:
        page.get_by_role("button", name="Export plot 2 as PNG").click()
    path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(path)
    width, height = png_size(path.read_bytes())
    box = plots.nth(1).locator("canvas").bounding_box()
    assert dl.value.suggested_filename == f"live_run{live_run['id']}_plot2.png"
    assert width >= box["width"] and height > box["height"]

    operator.post(f"/api/runs/{live_run['id']}/stop")
    page.get_by_role("listitem").filter(has_text="stop: stopped by the operator").wait_for()
    assert wait_status(operator, live_run["id"], ("done", "aborted", "failed"))["status"] == "done"


def test_stored_runs_review_overlay_compare_with_simulation_and_download(page, live_run, operator,
                                                                         tmp_path: Path) -> None:
    wait_status(operator, live_run["id"], ("done", "aborted", "failed"))
    other = operator.post("/api/runs", json=SHORT_RUN).json()["id"]
    assert wait_status(operator, other, ("done", "aborted", "failed"), 60)["status"] == "done"
    page.goto(page.url.split("?")[0])
    status = page.get_by_role("status", name="Run status")

    # review: the stopped run, whole (decimated), then zoomed to full resolution
    t0 = time.monotonic()
    # every stored run in the picker says what made it
    page.get_by_label("Run to show").locator(f'option[value="{live_run["id"]}"]').wait_for(state="attached")
    labels = page.get_by_label("Run to show").locator("option").all_inner_texts()[1:]  # after "Live"
    assert labels and all(re.match(r"run \d+ · (experiment|series \d+ run \d+|valve test|leak test|rig check|calibration)",
                                   label) for label in labels), labels
    page.get_by_label("Run to show").select_option(str(live_run["id"]))
    status.filter(has_text=f"Run {live_run['id']}: stopped.").wait_for()
    page.get_by_text("Min/max decimated").wait_for()
    print(f"review of run {live_run['id']} drawn {time.monotonic() - t0:.2f} s after choosing it")
    energy = page.get_by_role("table", name="Energy per period")
    assert energy.get_by_role("row").count() >= 7  # header and Table 4.2's six rows (+ air drawn in)
    assert energy.get_by_role("row").nth(1).get_by_role("rowheader").inner_text() == "Airflow input (mg)"
    page.get_by_role("listitem").filter(has_text="gain change").first.wait_for()
    for _ in range(3):
        page.get_by_role("button", name="Zoom in").click()
    page.get_by_text("Full resolution").wait_for()

    # overlay of the other run: both in the legend, differences as numbers
    page.get_by_role("button", name="Reset zoom").click()
    page.get_by_label("Overlay run").select_option(str(other))
    diffs = page.get_by_role("table", name="Differences")
    diffs.get_by_role("row").filter(has_text="angle (deg)").wait_for()
    assert f"run {live_run['id']} minus run {other}" in diffs.inner_text()
    page.locator(".u-legend").first.get_by_text(f"run {other} angle measured").wait_for()
    # the figures of the window follow the zoom (they were the whole run's from the energy window's start)
    in_view = diffs.get_by_role("columnheader", name=re.compile(r"^RMS in view \("))
    expect(in_view).to_have_text(re.compile(r"\d–\d"))
    expect(diffs.locator('[data-in-view="theta_deg"]')).to_have_text(re.compile(r"^\d+\.\d{3}$"))
    whole = in_view.inner_text()
    page.get_by_role("button", name="Zoom in").click()
    expect(in_view).not_to_have_text(whole)  # (past the shorter run's end: "–", no common samples)
    shot(page, "workspace_overlay")

    # compare with simulation
    t0 = time.monotonic()
    page.get_by_role("button", name="Compare with simulation").click()
    side = page.get_by_role("table", name="Energy side by side")
    side.get_by_role("columnheader", name="simulation").wait_for()
    print(f"comparison with the simulation shown {time.monotonic() - t0:.2f} s after the click")
    rms = diffs.get_by_role("row").filter(has_text="angle (deg)").get_by_role("cell").first.inner_text()
    assert float(rms) >= 0.0
    page.locator(".u-legend").first.get_by_text("simulation angle measured").wait_for()
    shot(page, "workspace_simulation")
    # every legend entry of the run and its simulation, every title, axis label and tick label, shown
    # whole on a laptop and a desktop (the legend scrolled, the overlay's entries cut off, at both sizes)
    size = page.viewport_size
    for width, height in ((1366, 768), (1920, 1080)):
        page.set_viewport_size({"width": width, "height": height})
        page.wait_for_function("w => document.querySelector('.uplot').offsetWidth < w", arg=width)
        wait_for_layout(page)  # the plots' resize, a frame or two on
        assert cut_text(page) == [], width
        assert cut_axes(page) == [], width
    page.set_viewport_size(size)

    # every download format of the reviewed run
    signatures = {"CSV": (".csv", b"t_s [s],"), "MAT": (".mat", b"MATLAB 5.0"), "MCAP": (".mcap", b"\x89MCAP0\r\n"),
                  "PDF report": ("_report.pdf", b"%PDF"), "JSON report": ("_report.json", b"{")}
    for name, (suffix, magic) in signatures.items():
        with page.expect_download() as dl:
            page.get_by_role("link", name=name, exact=True).click()
        path = tmp_path / dl.value.suggested_filename
        dl.value.save_as(path)
        assert dl.value.suggested_filename == f"run{live_run['id']}{suffix}"
        assert path.read_bytes().startswith(magic), name
    report = json.loads((tmp_path / f"run{live_run['id']}_report.json").read_text())
    assert report["run"]["outcome"] == "stopped" and report["software"]["git"]


def test_a_trip_and_its_reset_reach_the_dashboard_while_the_workspace_shows_the_run(page, operator,
                                                                                    served: Served) -> None:
    """The dashboard and the workspace in one browser (a user once waited 8.9 s for Reset with a
    workspace tab open): the dashboard's e-stop trips the run the workspace is drawing, both show
    it, and the dashboard's Reset brings the rig back to idle, shown there."""
    page.goto(served.url + "/workspace")
    # long enough to outlast a second page's login on a loaded host: the e-stop ends it
    run_id = operator.post("/api/runs", json={**LIVE_RUN, "run": {"duration_s": 600.0}}).json()["id"]
    page.get_by_role("status", name="Run status").filter(has_text=f"Live: run {run_id}").wait_for()
    dashboard = page.context.new_page()
    dashboard.goto(served.url + "/")
    dashboard.get_by_role("button", name="Take control").click()  # from the API client that started the run
    dashboard.get_by_role("button", name="Yes, take control").click()
    dashboard.get_by_text("Wes, you have control").wait_for()
    assert operator.get(f"/api/runs/{run_id}").json()["status"] == "running"
    dashboard.get_by_role("button", name="EMERGENCY STOP").click()
    dashboard.get_by_role("alert").filter(has_text="TRIPPED: estop, by Wes").wait_for()
    page.bring_to_front()  # the user looks at the workspace
    page.get_by_role("listitem").filter(has_text="trip").first.wait_for()  # on the workspace's time axis
    # and its status line no longer reads as a run going on
    page.get_by_role("status", name="Run status").filter(has_text=f"Live: run {run_id} (ended)").wait_for()
    assert wait_status(operator, run_id, ("done", "aborted", "failed"))["status"] == "aborted"
    dashboard.bring_to_front()
    dashboard.get_by_role("button", name="Reset").click()
    dashboard.get_by_text(re.compile(r"State:\s*idle")).wait_for()
    expect(dashboard.get_by_role("alert").filter(has_text="TRIPPED")).to_have_count(0)
    assert operator.get("/api/health").json()["controller"]["state"] == "idle"
    dashboard.close()
    page.reload()  # opened after the run: its last window, told as ended
    page.get_by_role("status", name="Run status").filter(has_text=f"Live: run {run_id} (ended)").wait_for()
