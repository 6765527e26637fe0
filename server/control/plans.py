"""What an operator asks of the rig's procedures: one definition of each plan with its defaults
and ranges, shared by the CLI, the HTTP API (request bodies) and the dashboard (its fields)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from ppam_core.signals import SignalKind

VALVE_TEST_START_BAR_ABS = {"inlet": 1.5, "exhaust": 3.0}


class _Plan(BaseModel):
    # strict: a bool or a float is never taken for an int (a JSON `true` must not pulse valve 1)
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class ValveTestPlan(_Plan):
    muscle: int = Field(..., ge=1, le=2, description="muscle 1 or 2")
    signal: SignalKind = Field(..., description="valve signal to pulse")
    pulses: int = Field(5, ge=1, le=20, description="number of pulses")
    pulse_s: float = Field(0.02, ge=0.006, le=0.2, description="valve open time per pulse (s)")
    gap_s: float = Field(0.08, ge=0.01, le=1.0, description="closed time between pulses (s)")
    start_bar_abs: float | None = Field(None, ge=1.2, le=4.0,
                                        description="start pressure (bar abs); default 1.5 for an inlet, 3.0 for an exhaust")
    tolerance: float = Field(0.25, gt=0.0, le=1.0, description="allowed relative error of the pressure slope")

    @property
    def is_inlet(self) -> bool:
        return self.signal.startswith("inlet")

    def start_pressure(self) -> float:
        if self.start_bar_abs is not None:
            return self.start_bar_abs
        return VALVE_TEST_START_BAR_ABS["inlet" if self.is_inlet else "exhaust"]


class LeakTestPlan(_Plan):
    muscle: int | None = Field(None, ge=1, le=2, description="the muscle judged (both are filled); none: both")
    fill_bar_abs: float = Field(2.5, ge=1.2, le=4.0, description="both muscles are filled to this pressure (bar abs)")
    settle_s: float = Field(0.3, ge=0.0, le=5.0, description="wait after filling before measuring (s)")
    hold_s: float = Field(2.0, ge=0.5, le=30.0, description="closed-valve measuring time (s)")
    tolerance_bar_s: float = Field(0.02, gt=0.0, le=1.0, description="largest pressure loss that passes (bar/s)")
