"""A series driven from the dashboard's Series tab to its result (docs/series.md): the form,
the progress, the objective filling in run by run, the result with the offline curve and the
links to the plot workspace and the downloads. Its own service: the series holds the rig."""

from __future__ import annotations

import re
import time
from pathlib import Path

import httpx
import pytest
from browser_session import log_in, shot
from serve_process import AUTH, Served, start_serve, stop_serve

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Served:
    s = start_serve(tmp_path_factory.mktemp("series_ui") / "data")
    with httpx.Client(base_url=s.url, headers=AUTH, timeout=30.0) as c:
        assert c.patch("/api/config", json={"run": {"duration_s": 1.5}, "energy": {"start_s": 0.5}}).status_code == 200
        assert c.delete("/api/lease").status_code in (200, 204)
    yield s
    stop_serve(s)


def test_a_series_runs_from_the_series_tab_to_its_result(service: Served, browser, tmp_path: Path) -> None:
    page = log_in(browser, service.url, "Ada", {"width": 1366, "height": 768})
    try:
        page.get_by_role("tab", name="Series").click()
        for label, value in (("From", "14"), ("To", "26"), ("Step (grid)", "12"), ("Frequencies (Hz)", "1.75"),
                             ("Rest at most (s)", "0.6"), ("Still within (deg)", "180")):
            page.get_by_label(label, exact=True).fill(value)
        page.get_by_role("button", name="Start series").click()
        page.get_by_text(re.compile(r"Series 1 \(grid\): running")).or_(
            page.get_by_text(re.compile(r"Series 1 \(grid\): done"))).first.wait_for(timeout=60_000)
        page.get_by_text(re.compile(r"Series 1 \(grid\): done, 2 of 2 runs")).wait_for(timeout=120_000)
        page.get_by_text(re.compile(r"Optimum: .*controller\.ps_nm = (14|26)")).wait_for()
        page.get_by_role("link", name="result.png").wait_for(timeout=120_000)  # offline curves simulated
        shot(page, "series_result")
        with httpx.Client(base_url=service.url, headers=AUTH, timeout=30.0) as c:
            doc = c.get("/api/series/1").json()
            assert doc["status"] == "done" and [r["values"]["controller.ps_nm"] for r in doc["runs"]] == [14.0, 26.0]
            assert all(r["values"]["trajectory.frequency_hz"] == 1.75 for r in doc["runs"])
            best = min(doc["runs"], key=lambda r: r["objective"])["run_id"]
        link = page.get_by_role("link", name=re.compile(rf"optimum's run {best} in the plot workspace"))
        assert link.get_attribute("href") == f"/workspace?run={best}"
        assert page.locator(".uplot").filter(has_text="per period, series 1").count() >= 1 or \
            page.get_by_text("exergy_in_j per period, series 1").count() >= 1
    finally:
        page.context.close()


def test_a_bad_series_from_the_form_is_refused_by_name_and_nothing_starts(service: Served, browser) -> None:
    with httpx.Client(base_url=service.url, headers=AUTH, timeout=30.0) as c:  # control free again
        assert c.post("/api/lease", json={"force": True}).status_code == 200
        assert c.delete("/api/lease").status_code in (200, 204)
    page = log_in(browser, service.url, "Ada", {"width": 1366, "height": 768})
    try:
        page.get_by_role("tab", name="Series").click()
        page.get_by_label("From", exact=True).fill("10")
        page.get_by_label("To", exact=True).fill("90")
        page.get_by_label("Step (grid)", exact=True).fill("40")
        before = len(httpx.get(service.url + "/api/series", headers=AUTH).json())
        page.get_by_role("button", name="Start series").click()
        page.get_by_text(re.compile(r"controller\.ps_nm = 90\.0.*allowed range \[1, 60\]")).first.wait_for()
        time.sleep(0.5)
        assert len(httpx.get(service.url + "/api/series", headers=AUTH).json()) == before
    finally:
        page.context.close()
