"""How a run ended, decided in one place and written once: the run's stop document (Bluesky's
stop document in miniature), stored in the runs table's `stop` column beside its start (the
configuration, versions, backend).

`exit_status`: completed (its whole duration), stopped (an operator or its series ended it
early; its data kept), aborted (a trip: the safe state ended it), failed (it could not be run
or recorded). `reason`: completed | stopped | the trip's reason (estop, web_lost, shutdown,
overpressure, watchdog, ...) | storage_error | failed | controller_lost (its process died before
writing one; written by the next one's recovery). The run's status follows from it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

ExitStatus = Literal["completed", "stopped", "aborted", "failed"]
RUN_STATUS = {"completed": "done", "stopped": "done", "aborted": "aborted", "failed": "failed"}
CONTROLLER_LOST = "controller_lost"


@dataclass(frozen=True)
class StopDocument:
    exit_status: ExitStatus
    reason: str
    ticks: int
    samples: int
    who: str | None = None  # who ended it, when someone did (an e-stop's source)

    @property
    def status(self) -> str:
        return RUN_STATUS[self.exit_status]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def stop_of(end: str, trip: Any, ticks: int, samples: int) -> StopDocument:
    """From the executor's end (completed | stopped | tripped | failed) and the interlock's trip
    record (None when it did not trip)."""
    if end in ("completed", "stopped", "failed"):
        return StopDocument(end, end, ticks, samples)  # type: ignore[arg-type]
    reason = trip.reason if trip is not None else "tripped"
    who = (trip.detail or {}).get("source") if trip is not None else None
    # a run that could not be recorded failed; the rig did nothing wrong
    return StopDocument("failed" if reason == "storage_error" else "aborted", reason, ticks, samples,
                        who if isinstance(who, str) else None)


def lost(reason: str = CONTROLLER_LOST) -> StopDocument:
    """A run its process never finished (killed, power cut), found by the next one's recovery."""
    return StopDocument("aborted", reason, 0, 0)


def stop_from_legacy(status: str, summary: dict | None) -> dict[str, Any] | None:
    """The stop document of a run stored before stop documents were kept (its summary's end and
    ended_by), None for one that has not ended."""
    if status not in RUN_STATUS.values():
        return None
    s = summary or {}
    end, by = s.get("end"), s.get("ended_by")
    exit_status = {"done": "stopped" if end == "stopped" or by == "stopped" else "completed",
                   "aborted": "aborted", "failed": "failed"}[status]
    return StopDocument(exit_status, by or end or (CONTROLLER_LOST if status == "aborted" else exit_status),  # type: ignore[arg-type]
                        int(s.get("ticks") or 0), int(s.get("samples") or 0)).as_dict()
