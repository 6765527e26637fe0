"""Request and response models of the HTTP API (the configuration itself is ppam_core's schema)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field

from ppam_core.config import schema_field
from ppam_core.identification.menu import MENU
from ppam_core.identification.valve_verdict import BLOCKED_BELOW, C_TOLERANCE, VERDICTS
from server.runs.identification_job import MAX_RUNS as MAX_IDENTIFY_RUNS
from server.runs.storage import RunStatus

MAX_RUN_ID = 2**62  # SQLite integers are 64-bit: larger ids cannot exist (and must not overflow)
RunId = Annotated[int, PathParam(ge=0, le=MAX_RUN_ID, description="run id (GET /api/runs)")]


class _Strict(BaseModel):
    """A request body: unknown keys refused, JSON types taken as they are (no "1" for 1, no 0 for
    false, no true or 1.0 for an int). Whole numbers are `int` fields with bounds, never
    `Literal[1, 2]`: pydantic matches int literals by equality, so true and 1.0 passed as 1."""

    model_config = ConfigDict(extra="forbid", strict=True)


class _Open(BaseModel):
    """A response that documents its main keys and may carry more."""

    model_config = ConfigDict(extra="allow")


class RunCreated(BaseModel):
    id: int


RUN_STATUS = RunStatus


class RunView(_Open):
    id: int
    created: str
    ended: str | None
    backend: str
    status: RUN_STATUS
    kind: str = Field("run", description="what made it: run (an experiment), or the procedure that stored its ticks: "
                      "valve_test, leak_test, rig_check, calibration")
    series: dict[str, Any] | None = Field(None, description="the series that made it: {id, index, rest} (ended runs)")
    ended_by: str | None = Field(None, description="completed | stopped (an operator) | failed | a trip's reason "
                                 "(estop, shutdown, storage_error, overpressure, ...) | controller_lost; "
                                 "null while queued or running")
    stop: dict[str, Any] | None = Field(None, description="how it ended (once it has): exit_status completed|stopped|"
                                        "aborted|failed, reason, ticks, samples, who")
    summary: dict[str, Any] | None = Field(None, description="energy per period, tracking, p_s (when ended); the run "
                                           "a procedure stored: `kind` and its verdict under that kind's name")
    loop: dict[str, Any] | None = Field(None, description="loop timing: ticks, missed, jitter (when ended)")


class Event(_Open):
    t_s: float | None = Field(None, description="time into the run (s), if the loop logged it")
    wall: str = Field(..., description="wall-clock time")
    kind: str = Field(..., description="start, operator_stop, estop, reset, trip, audit, aborted, ...")
    detail: dict[str, Any] = Field(..., description="what happened; operator actions name `who` (audit) "
                                                    "or `source` (estop)")


class RunDetail(RunView):
    config: dict[str, Any]
    samples: int = Field(..., description="ticks stored")
    events: list[Event]


class RunStopping(BaseModel):
    stopping: int


class Estopped(BaseModel):
    state: Literal["tripped"]


class ResetDone(BaseModel):
    state: Literal["idle"]


class GainsResult(_Open):
    kp: float
    kd: float
    ki: float
    applied_to_run: bool


class ValveConductance(BaseModel):
    """The pulsed valve's conductance fitted from the test's record (ppam_core/identification/valve.py)."""

    key: str = Field(..., description="the fitted key, model.pneumatics.valve_c_scale[i] of the pulsed signal")
    nominal_c_std_l_min_bar: float | None = Field(None, description="valve_c x valve_c_scale[i] of the configuration, "
                                                  "per valve (an exhaust signal drives a pair)")
    c_std_l_min_bar: float | None = Field(None, description="fitted conductance per valve (Std.l/min/bar)")
    stderr_std_l_min_bar: float | None = Field(None, description="its standard error; null when undetermined")
    ratio: float | None = Field(None, description="fitted / nominal")
    ratio_stderr: float | None = None
    verdict: Literal[VERDICTS] = Field(..., description="within tolerance | weak (below 1 - tolerance) | blocked "
                                       f"(below {BLOCKED_BELOW:g}) | above nominal | not identifiable | not fitted")
    tolerance: float = Field(C_TOLERANCE, description="allowed |ratio - 1| for `within tolerance`")
    note: str = ""


class ValveTestResult(_Open):
    muscle: int
    signal: str
    pressure_slope_bar_s: float
    expected_slope_bar_s: float
    ratio: float | None = None
    model_config = ConfigDict(extra="allow", populate_by_name=True)
    passed: bool = Field(..., alias="pass", serialization_alias="pass")
    samples: dict[str, Any]
    run_id: int | None = Field(None, description="the run the test's every tick was stored as (ppam identify --run ID); "
                               "null when the disk refused it")
    conductance: ValveConductance


class LeaseView(BaseModel):
    holder: str | None
    remaining_s: float


class LeaseTaken(BaseModel):
    holder: str


class LeaseReleased(BaseModel):
    released: bool


class LeakTestResult(_Open):
    muscle: int | None = Field(..., description="the judged muscle (null: both)")
    pressure_slope_bar_s: float = Field(..., description="slope of P (V/V0)^n of the closed muscle (bar/s): "
                                                         "~0 when tight, negative when it leaks")
    tolerance_bar_s: float
    model_config = ConfigDict(extra="allow", populate_by_name=True)
    passed: bool = Field(..., alias="pass", serialization_alias="pass")
    samples: dict[str, Any]


class GainsBody(_Strict):
    kp: float = schema_field("controller.kp")
    kd: float = schema_field("controller.kd")
    ki: float = schema_field("controller.ki")


class LeaseBody(_Strict):
    force: bool = Field(False, description="take the lease over from its holder")


class Message(BaseModel):
    detail: str | list[str] = Field(..., description="what is wrong; for 422 one item per problem, naming the key")


class Health(BaseModel):
    model_config = ConfigDict(extra="allow")
    status: str
    backend: str
    controller_pid: int | None
    controller: dict[str, Any]
    estop_url: str | None = Field(None, description="the e-stop path of its own (the rig process's listener): "
                                  "POST it with 'Authorization: Bearer <token>'; no load on this web process "
                                  "delays it")


PARTIAL_CONFIG_EXAMPLE = {"trajectory": {"frequency_hz": 2.0}, "run": {"duration_s": 4}}


# -- model identification ----------------------------------------------------------------
_MENU_TEXT = ", ".join(MENU)


class IdentifyBody(_Strict):
    runs: list[Annotated[int, Field(ge=0, le=MAX_RUN_ID)]] = Field(
        ..., min_length=1, max_length=MAX_IDENTIFY_RUNS, description="stored runs to fit (GET /api/runs), 1 to 20")
    params: list[str] = Field(..., min_length=1, max_length=len(MENU),
                              description=f"the parameters to estimate, keys of the menu: {_MENU_TEXT}")
    bounds: dict[str, Annotated[list[float], Field(min_length=2, max_length=2)]] = Field(
        default_factory=dict, description="search bounds [lo, hi] of some of `params` (each must contain the nominal "
                                          "value, within the key's schema range); the others keep the menu's")


class ParameterEstimateView(BaseModel):
    value: float
    stderr: float | None = Field(..., description="null: the data cannot determine it")
    initial: float = Field(..., description="the nominal value (the current configuration) the fit started from")
    bounds: list[float]
    identifiable: bool
    note: str


class CorrelationView(BaseModel):
    keys: list[str]
    matrix: list[list[float | None]] = Field(..., description="null where a parameter is not determined")


class ResidualRms(BaseModel):
    before: dict[str, float] = Field(..., description="simulated - measured, nominal model: theta_deg, p1_bar, p2_bar")
    after: dict[str, float] = Field(..., description="the same with the identified model")


class IdentificationView(_Open):
    runs: list[int]
    parameters: dict[str, ParameterEstimateView]
    correlation: CorrelationView
    unidentifiable: list[str] = Field(..., description="the parameters the records cannot separate (see warnings)")
    warnings: list[str] = Field(..., description="correlated or undetermined parameters and pairs, in words")
    residual_rms: ResidualRms
    wall_s: float
    evaluations: int = Field(..., description="replays of the records")


class UseModelBody(_Strict):
    values: dict[str, float] = Field(..., description="menu keys (as in POST /api/identify) and the values to write "
                                                      "into the configuration, e.g. {\"model.pendulum.m1_kg\": 5.4}")
