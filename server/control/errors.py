"""The errors of the rig process and its client, and their form on the pipe between them: the
rig process sends an error as a small dict, the client raises it again as the same type."""

from __future__ import annotations

import numpy as np

from hardware.interlock import TripRecord
from hardware.owner_lock import InUse
from ppam_core.config import ConfigError
from server.datadir import StartRefused
from server.runs.storage import StorageError


class Refused(RuntimeError):
    """The command is not allowed in the current state (HTTP 409)."""


class ProcedureRefused(RuntimeError):
    """The test would be unsafe or cannot run now; nothing was done."""


class ProcedureTripped(RuntimeError):
    """The interlock tripped during the test (the rig is in the safe state). `record`: the
    test's ticks until then (run layout) when it had begun, else None."""

    record: np.ndarray | None = None


def trip_cause(rec: TripRecord | None) -> str:
    """The latch's cause for a message, e.g. "estop, source=api-token, latched before this service started; ..."."""
    if rec is None:
        return "?"
    parts = [rec.reason] + [f"{k}={rec.detail[k]}" for k in ("source", "error") if k in rec.detail]
    if rec.detail.get("restored"):
        parts.append("latched before this service started; POST /api/reset clears it")
    return ", ".join(parts)


def reset_first(rec: TripRecord | None) -> str:
    """The refusal of anything that needs an untripped rig, naming the latch's cause."""
    return f"interlock tripped ({trip_cause(rec)}): reset first"


class RigUnavailable(RuntimeError):
    pass


class RigError(RuntimeError):
    pass


def encode_error(exc: BaseException) -> dict:
    if isinstance(exc, ConfigError):
        return {"type": "ConfigError", "message": str(exc), "problems": exc.problems}
    if isinstance(exc, Refused | ProcedureRefused | ProcedureTripped):
        return {"type": "Refused", "message": str(exc)}
    if isinstance(exc, StorageError):
        return {"type": "StorageError", "message": str(exc)}
    if isinstance(exc, StartRefused | InUse):
        return {"type": "StartRefused", "message": str(exc)}
    return {"type": "RigError", "message": f"{type(exc).__name__}: {exc}"}


def decode_error(payload: dict) -> Exception:
    kind, message = payload.get("type"), payload.get("message", "")
    if kind == "ConfigError":
        return ConfigError(payload.get("problems") or [message])
    if kind == "Refused":
        return Refused(message)
    if kind == "StorageError":
        return StorageError(message)
    if kind == "StartRefused":
        return StartRefused(message)
    return RigError(message)
