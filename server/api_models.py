"""Request and response models of the HTTP API (the configuration itself is ppam_core's schema)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RunCreated(BaseModel):
    id: int


class ValveTestBody(_Strict):
    muscle: Literal[1, 2] = Field(..., description="muscle 1 or 2")
    signal: Literal["inlet_a", "inlet_b", "exhaust_a", "exhaust_b"] = Field(..., description="valve signal to pulse")
    pulses: int = Field(5, ge=1, le=20, description="number of pulses")
    pulse_s: float = Field(0.02, ge=0.006, le=0.2, description="valve open time per pulse (s)")
    gap_s: float = Field(0.08, ge=0.01, le=1.0, description="closed time between pulses (s)")


class GainsBody(_Strict):
    kp: float = Field(..., ge=0.0, le=10000.0, description="proportional gain (1/s^2)")
    kd: float = Field(..., ge=0.0, le=500.0, description="derivative gain (1/s)")
    ki: float = Field(..., ge=0.0, le=50000.0, description="integral gain (1/s^3)")


class LeaseBody(_Strict):
    force: bool = Field(False, description="take the lease over from its holder")


class Message(BaseModel):
    detail: str | list[str]


class Health(BaseModel):
    model_config = ConfigDict(extra="allow")
    status: str
    backend: str
    controller_pid: int | None
    controller: dict[str, Any]


PARTIAL_CONFIG_EXAMPLE = {"trajectory": {"frequency_hz": 2.0}, "run": {"duration_s": 4}}
