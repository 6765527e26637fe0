"""The control lease: one operator at a time may start, stop, reset, test valves or change
the configuration; everyone else authenticated is an observer. The e-stop is not leased:
anyone who can see the rig may stop it.

The lease is taken implicitly by the first controlling action when nobody holds it, renewed by
every action, and lapses after `ttl_s` of inactivity, so a closed browser tab does not lock
the rig out. `force` takes it over explicitly (audited by the caller).

The holder is a principal id (one login session, or the API token) with the operator name
people read; two sessions with the same name are still two holders.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

LEASE_TTL_S = 300.0


class LeaseHeld(Exception):
    def __init__(self, holder: str, remaining_s: float):
        self.holder = holder
        self.remaining_s = remaining_s
        super().__init__(
            f"the control lease is held by {holder} for another {remaining_s:.0f} s of inactivity; "
            "you are an observer (POST /api/lease with {\"force\": true} to take over)"
        )


@dataclass(frozen=True)
class LeaseState:
    holder: str | None  # the holder's operator name
    remaining_s: float
    holder_id: str | None = None


class ControlLease:
    def __init__(self, ttl_s: float = LEASE_TTL_S, clock=time.monotonic):
        self._ttl_s = ttl_s
        self._clock = clock
        self._holder: str | None = None
        self._holder_name: str | None = None
        self._expires = 0.0
        self._lock = threading.Lock()

    def state(self) -> LeaseState:
        with self._lock:
            now = self._clock()
            if self._holder is None or self._expires <= now:
                return LeaseState(None, 0.0)
            return LeaseState(self._holder_name, self._expires - now, self._holder)

    def acquire(self, who: str, force: bool = False, name: str | None = None) -> bool:
        """Take or renew the lease; False (nothing changes) when someone else holds it and not force.
        Returns True on success."""
        with self._lock:
            now = self._clock()
            free = self._holder is None or self._expires <= now or self._holder == who
            if not free and not force:
                return False
            self._holder, self._holder_name, self._expires = who, name or who, now + self._ttl_s
            return True

    def require(self, who: str, name: str | None = None) -> None:
        if not self.acquire(who, name=name):
            st = self.state()
            raise LeaseHeld(st.holder or "?", st.remaining_s)

    def release(self, who: str) -> bool:
        with self._lock:
            if self._holder != who:
                return False
            self._holder, self._holder_name, self._expires = None, None, 0.0
            return True
