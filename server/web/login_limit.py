"""Wrong tokens, at the login page and as `Authorization: Bearer`: after `max_failures` within
`window_s` from one client, every attempt from that client that presents a token answers 429
with Retry-After until the oldest failure leaves the window; after `max_overall` from all
clients together (an attacker rotating 127.0.0.2, .3, ... gets no more), every client's does.
A 24-character random token cannot be guessed at 5 tries a minute; the limit keeps a script
from trying at thousands a second (and from flooding the audit log: only counted failures are
audited, so at most `max_overall` a minute).

Memory is bounded: at most `max_clients` addresses are tracked, the least recently failing
forgotten first.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable

MAX_FAILURES = 5
WINDOW_S = 60.0
MAX_OVERALL = 50
MAX_CLIENTS = 10_000


class FailedLogins:
    def __init__(self, max_failures: int = MAX_FAILURES, window_s: float = WINDOW_S,
                 max_clients: int = MAX_CLIENTS, clock: Callable[[], float] = time.monotonic,
                 max_overall: int = MAX_OVERALL):
        self.max_failures = max_failures
        self.max_overall = max_overall
        self.window_s = window_s
        self._max_clients = max_clients
        self._clock = clock
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()
        self._overall: deque[float] = deque()
        self._lock = threading.Lock()

    def _recent(self, client: str, now: float) -> deque[float]:
        times = self._failures.get(client, deque())
        return _within(times, now - self.window_s)

    def retry_after_s(self, client: str) -> int:
        """0 when `client` may try; else whole seconds until it may."""
        with self._lock:
            now = self._clock()
            wait = 0
            for times, limit in ((self._recent(client, now), self.max_failures),
                                 (_within(self._overall, now - self.window_s), self.max_overall)):
                if len(times) >= limit:
                    wait = max(wait, math.ceil(times[-limit] + self.window_s - now), 1)
            return wait

    def record_failure(self, client: str) -> bool:
        """Count one wrong token; True when this failure starts a lock-out (the client's or everyone's)."""
        with self._lock:
            now = self._clock()
            times = self._recent(client, now)
            times.append(now)
            self._failures[client] = times
            self._failures.move_to_end(client)
            while len(self._failures) > self._max_clients:
                self._failures.popitem(last=False)
            overall = _within(self._overall, now - self.window_s)
            overall.append(now)
            return len(times) == self.max_failures or len(overall) == self.max_overall


def _within(times: deque[float], since: float) -> deque[float]:
    while times and times[0] <= since:
        times.popleft()
    return times


TOKEN_BURST = 10
TOKEN_PER_S = 1.0
TOKEN_OVERALL_BURST = 50
TOKEN_OVERALL_PER_S = 5.0
TOKEN_REPORT_S = 10.0


class FailedTokens:
    """Wrong `Authorization` tokens: a bucket of `burst` failures per client refilling at `per_s`,
    and one for all clients together. While a client's (or everyone's) bucket is empty, every
    request of it that presents a token answers 429, checked before the token: a guesser gets at
    most `per_s` evaluated guesses a second (everyone together `overall_per_s`), and a script that
    mistyped its token recovers within a second of stopping. A correct token costs nothing.

    `record_failure` says when to audit: the first failure, then at most once per `report_s` per
    client, with the number of failures since the last report.
    """

    def __init__(self, burst: int = TOKEN_BURST, per_s: float = TOKEN_PER_S,
                 overall_burst: int = TOKEN_OVERALL_BURST, overall_per_s: float = TOKEN_OVERALL_PER_S,
                 report_s: float = TOKEN_REPORT_S, max_clients: int = MAX_CLIENTS,
                 clock: Callable[[], float] = time.monotonic):
        self.burst, self.per_s, self.report_s = burst, per_s, report_s
        self._overall_burst, self._overall_per_s = overall_burst, overall_per_s
        self._max_clients = max_clients
        self._clock = clock
        self._clients: OrderedDict[str, list[float]] = OrderedDict()  # [level, at, last report, unreported]
        self._overall = [float(overall_burst), clock()]
        self._lock = threading.Lock()

    def _client(self, client: str, now: float) -> list[float]:
        entry = self._clients.get(client)
        if entry is None:
            entry = [float(self.burst), now, -math.inf, 0.0]
            self._clients[client] = entry
            while len(self._clients) > self._max_clients:
                self._clients.popitem(last=False)
        entry[0] = min(float(self.burst), entry[0] + (now - entry[1]) * self.per_s)
        entry[1] = now
        return entry

    def _refill_overall(self, now: float) -> None:
        level, at = self._overall
        self._overall = [min(float(self._overall_burst), level + (now - at) * self._overall_per_s), now]

    def retry_after_s(self, client: str) -> int:
        """0 when `client` may present a token now; else whole seconds until it may."""
        with self._lock:
            now = self._clock()
            entry = self._client(client, now)
            self._refill_overall(now)
            wait = max((1.0 - entry[0]) / self.per_s, (1.0 - self._overall[0]) / self._overall_per_s, 0.0)
            return 0 if wait <= 0 else max(1, math.ceil(wait))

    def record_failure(self, client: str) -> int | None:
        """Count one wrong token; the number of failures to audit now, or None (not due yet)."""
        with self._lock:
            now = self._clock()
            entry = self._client(client, now)
            self._clients.move_to_end(client)
            self._refill_overall(now)
            entry[0] = max(0.0, entry[0] - 1.0)
            self._overall[0] = max(0.0, self._overall[0] - 1.0)
            entry[3] += 1
            if now - entry[2] < self.report_s:
                return None
            count, entry[2], entry[3] = int(entry[3]), now, 0.0
            return count
