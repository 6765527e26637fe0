"""The dashboard's number fields in headless Debian Chromium through the real `ppam serve`, the
operator alone: a live gain, a trajectory field and a sweep field each apply their whole text or
nothing, with the reason under the field, and an action reading a field that is not a number is
refused naming it."""

from __future__ import annotations

import re

import httpx
import pytest
from browser_session import free_the_lease, log_in, wait_config
from playwright.sync_api import expect
from serve_process import Served

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def ada(served: Served, browser):
    """The operator, who has taken control."""
    free_the_lease(served.url)
    page = log_in(browser, served.url, "Ada")
    page.get_by_role("button", name="Take control").click()
    page.get_by_text("Ada, you have control").wait_for()
    yield page
    page.context.close()


# (typed, what the field says under it; None: a number, applied)
TYPED = (("4e", "not a number: 4e"), ("1.7x", "not a number: 1.7x"), ("", "empty: type a number"),
         ("abc", "not a number: abc"), ("nan", "not a number: nan"), ("inf", "not a number: inf"),
         (" 5 ", None), ("1e3", None))


def test_a_number_field_applies_its_whole_text_or_nothing(served: Served, ada) -> None:
    """A live gain, a trajectory field and a sweep field: a text that is not entirely a number is
    never applied (viser's own number input applied 4 for "4e" and 1.7 for "1.7x"); the field keeps
    it with the reason under it, and an action that reads the field is refused naming it."""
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


TYPE_AT_ONCE = """(entries) => {  // each field typed, then nothing: all in one task, no time between
    const setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
    for (const [label, text] of entries) {
        const input = [...document.querySelectorAll("label[for]")].find(l => l.textContent === label);
        const el = document.getElementById(input.htmlFor);
        setter.call(el, text);
        el.dispatchEvent(new InputEvent("input", {bubbles: true, inputType: "insertText", data: text}));
    }
}"""


def test_fields_typed_faster_than_the_panel_sends_all_apply(served: Served, ada) -> None:
    """viser's panel sends through one 50 ms throttle that keeps only its latest message: three
    fields typed within it lost the middle one. The page's gate sends each in turn."""
    api = httpx.Client(base_url=served.url, timeout=30.0)
    start = api.get("/api/config").json()["trajectory"]
    ada.get_by_role("tab", name="Trajectory").click()
    ada.get_by_label("Offset (deg)", exact=True).wait_for()
    typed = {"amplitude_deg": start["amplitude_deg"] + 1.0, "offset_deg": start["offset_deg"] + 1.0,
             "frequency_hz": round(start["frequency_hz"] + 0.1, 6)}
    labels = {"amplitude_deg": "Amplitude (deg)", "offset_deg": "Offset (deg)", "frequency_hz": "Frequency (Hz)"}
    for values in (typed, start):  # and back, the same way
        ada.evaluate(TYPE_AT_ONCE, [[labels[k], f"{values[k]:g}"] for k in labels])
        cfg = wait_config(api, lambda c, v=values: all(c["trajectory"][k] == v[k] for k in labels))
        assert {k: cfg["trajectory"][k] for k in labels} == {k: values[k] for k in labels}
    api.close()
