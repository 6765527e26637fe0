"""The Model tab's "Identify from runs" in headless Debian Chromium through the real `ppam serve`:
pick a stored run and a parameter, Identify (progress, then the result table and the residual
plots), Use as model: the configuration takes the identified value, audited with the browser's
operator name. Short: one 2 s run, one parameter."""

from __future__ import annotations

import re

import httpx
import pytest
from browser_session import log_in, scroll_to_plot, shot, text_input
from playwright.sync_api import expect
from serve_process import Served, wait_status

pytestmark = pytest.mark.browser
M1 = "model.pendulum.m1_kg"


def test_model_tab_identifies_a_stored_run_and_uses_the_result_as_the_model(served: Served, op, browser) -> None:  # noqa: F811
    r = op.post("/api/runs", json={"run": {"duration_s": 2.0}, "energy": {"start_s": 0.5}})
    run = wait_status(op, r.json()["id"], ("done", "aborted", "failed"))
    assert run["status"] == "done", run
    truth = run["config"]["model"]["pendulum"]["m1_kg"]  # the simulated rig ran the run's own model
    assert op.patch("/api/config", json={"model": {"pendulum": {"m1_kg": 5.9}}}).status_code == 200  # a wrong model
    op.delete("/api/lease")
    page = log_in(browser, served.url, "Ida")
    page.get_by_role("button", name="Take control").click()
    page.get_by_text("Ida, you have control").wait_for()
    page.get_by_role("tab", name="Model").click()
    page.get_by_text("Identify from runs", exact=True).click()
    page.get_by_role("button", name="Add run").click()  # the newest finished run is the one picked
    expect(text_input(page, "Runs to fit")).to_have_value(str(run["id"]))
    page.get_by_label("m1_kg", exact=True).check()
    page.get_by_role("button", name="Identify", exact=True).click()
    page.get_by_text(re.compile(rf"Identified from runs {run['id']} in \d")).wait_for(timeout=120_000)
    page.get_by_role("cell", name=re.compile(r"^5\.\d+ ± 0\.\d+$")).wait_for()  # the result table: value ± stderr
    scroll_to_plot(page, "Residual angle (deg), simulated - measured")
    shot(page, "15_identify")
    page.get_by_role("button", name="Use as model").click()
    page.get_by_text(re.compile(r"Configuration updated: model\.pendulum\.m1_kg = ")).wait_for()
    with httpx.Client(base_url=served.url, timeout=30.0) as api:
        m1 = api.get("/api/config").json()["model"]["pendulum"]["m1_kg"]
        audit = [e["detail"] for e in api.get("/api/events").json()
                 if e["kind"] == "audit" and e["detail"].get("action") == "use_identified_model"][-1]
    assert audit["who"] == "Ida" and audit["values"] == {M1: m1}
    assert abs(m1 - truth) < 0.02 * truth  # 5.9 became the rig's mass
    page.context.close()
