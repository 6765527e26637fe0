"""The web process's typed refusals: each front end phrases them its own way (HTTP status,
notification). `Invalid` (422, lists the problems naming field and range), `Conflict` (409),
`NotFound` (404), `StorageFailed` (507), `Unavailable` (503); `LeaseHeld` (409) is in
server.web.lease."""

from __future__ import annotations


class Invalid(Exception):
    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("; ".join(problems))


class Conflict(Exception):
    pass


class NotFound(Exception):
    pass


class StorageFailed(Exception):
    """The data directory cannot be written (a full disk): HTTP 507, nothing changed."""


class Unavailable(Exception):
    """The rig process is not answering (HTTP 503); the supervisor restarts it."""
