"""schemathesis against the OpenAPI schema of a real `ppam serve` (simulated rig), with the
operator token so that generated requests reach the handlers: no 5xx, every answer's status
is documented and its body matches the documented response model, the content types match.

One test per operation (schemathesis' public per-operation strategies under hypothesis'
`@given`, after the schema's own examples, each once). Bounded: a few generated cases per
operation (positive and negative generation), runs kept short by
the server's configuration (0.5 s) so that a generated `POST /api/runs {}` ends quickly. The
valve and leak tests are left out (a schema-valid plan may run for up to 24 or 30 s; their
validation is tested in test_api, test_security and test_valve_test), and so is `POST /api/identify`
(a schema-valid request identifies up to 20 runs: seconds to minutes of CPU each; its refusals
are tested in test_identify_api), and so is `POST /api/series` (a schema-valid series may make
hundreds of runs; its validation is tested in test_series_api), and so is the PDF report
(seconds of rendering per request; its
run id is the same validated path parameter as the other downloads', and test_api checks the
PDF), and the telemetry websocket (not an HTTP operation). The server is the module's own.
"""

from __future__ import annotations

import os
import time

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, find, given, settings
from hypothesis import strategies as st
from schemathesis import Case, GenerationMode
from schemathesis.specs.openapi.checks import positive_data_acceptance
from serve_process import TOKEN, fresh_service, start_serve, stop_serve

from server.web.app import CONFIG_BODY_OPERATIONS
from server.web.routes.workspace import WINDOW_OPERATIONS

AUTH = {"Authorization": f"Bearer {TOKEN}"}
# PPAM_FUZZ_EXAMPLES=200 for a deeper, randomised run by hand; make test: 12 per operation, derandomised
EXAMPLES = int(os.environ.get("PPAM_FUZZ_EXAMPLES", "12"))
DEEP = "PPAM_FUZZ_EXAMPLES" in os.environ
SHORT_RUNS = {"run": {"duration_s": 0.5}, "energy": {"start_s": 0.1}}


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory: pytest.TempPathFactory):
    """A `ppam serve` of its own, with short runs: generated runs carry random (valid) models,
    and on the simulated rig a run's model is the rig's physics, so they must not reach the
    session's shared service that the other tests use."""
    served = start_serve(tmp_path_factory.mktemp("fuzz") / "data")
    try:
        with httpx.Client(base_url=served.url, headers=AUTH, timeout=30.0) as c:
            fresh_service(c)
            assert c.put("/api/config", json=SHORT_RUNS).status_code == 200
            run_id = c.post("/api/runs", json={}).json()["id"]  # one finished run, so downloads have data
            for _ in range(300):
                if c.get(f"/api/runs/{run_id}").json()["status"] != "running":
                    break
                time.sleep(0.1)
        yield served
    finally:
        stop_serve(served)


def _static_openapi() -> dict:
    """The app's schema without a server (the routes only; nothing is called). The test below
    checks that the live server publishes the same document."""
    from server.web.app import create_app
    from server.web.auth import Authenticator, OperatorToken

    return create_app(None, Authenticator(OperatorToken(TOKEN, "env"))).openapi()  # type: ignore[arg-type]


SPEC = _static_openapi()
schema = schemathesis.openapi.from_dict(SPEC).exclude(path="/api/valve-test").exclude(
    path="/api/leak-test").exclude(path="/api/identify").exclude(path="/api/series", method="POST").exclude(
    path="/api/runs/{run_id}/report.pdf")
# each operation is a test of its own (its own node id, so xdist's --dist loadfile runs them all)
OPERATIONS = {operation.label: operation for operation in (result.ok() for result in schema.get_all_operations())}
# JSON Schema cannot give each identified key its own range: a schema-valid value may get 422
USE_MODEL = ("/api/identify/apply", "post")


def test_live_schema_is_the_one_fuzzed(fuzz_server) -> None:
    assert httpx.get(fuzz_server.url + "/openapi.json").json() == SPEC


def _check(case: Case, url: str) -> None:
    excluded = []
    if (case.path, case.method.lower()) in WINDOW_OPERATIONS:
        excluded.append(positive_data_acceptance)  # t1 <= t0 is refused (documented), schema-valid
    if (case.path, case.method.lower()) == USE_MODEL:
        excluded.append(positive_data_acceptance)
    if (case.path, case.method.lower()) in CONFIG_BODY_OPERATIONS:
        # JSON Schema cannot say "energy.start_s < run.duration_s" and the other cross-field
        # rules (documented in the body's description): a schema-valid config may get 422.
        excluded.append(positive_data_acceptance)
        if isinstance(case.body, dict) and isinstance(case.body.get("run", {}), dict):
            run = dict(case.body.get("run", {}))
            if isinstance(run.get("duration_s", 0.5), int | float):
                run["duration_s"] = min(run.get("duration_s", 0.5), 1.0)  # no long runs here
            case.body = {**case.body, "run": run}
    response = case.call_and_validate(base_url=url, headers=AUTH, timeout=30, excluded_checks=excluded)
    assert response.status_code < 500, response.text
    if case.method == "PUT" and case.path == "/api/config" and response.status_code == 200:
        # keep generated runs short: a PUT of {} restores the 6 s default duration
        httpx.put(url + "/api/config", json=SHORT_RUNS, headers=AUTH, timeout=30)


@pytest.mark.parametrize("label", list(OPERATIONS))
def test_api_conforms_to_its_schema(label: str, fuzz_server) -> None:
    operation = OPERATIONS[label]
    for example in operation.get_strategies_from_examples():  # the schema's own examples, each once
        _check(find(example, lambda _: True), fuzz_server.url)

    @given(case=st.one_of(operation.as_strategy(GenerationMode.POSITIVE), operation.as_strategy(GenerationMode.NEGATIVE)))
    @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=not DEEP)
    def generated(case: Case) -> None:
        _check(case, fuzz_server.url)

    generated()
