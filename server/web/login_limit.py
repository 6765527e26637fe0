"""Failed logins per client: after `max_failures` wrong tokens within `window_s`, every login
attempt from that client answers 429 with Retry-After until the oldest failure leaves the
window. A 24-character random token cannot be guessed at 5 tries a minute; the limit keeps a
script from trying at thousands a second (and from flooding the audit log: only counted
failures and the start of a lock-out are audited).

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
MAX_CLIENTS = 10_000


class FailedLogins:
    def __init__(self, max_failures: int = MAX_FAILURES, window_s: float = WINDOW_S,
                 max_clients: int = MAX_CLIENTS, clock: Callable[[], float] = time.monotonic):
        self.max_failures = max_failures
        self.window_s = window_s
        self._max_clients = max_clients
        self._clock = clock
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()
        self._lock = threading.Lock()

    def _recent(self, client: str, now: float) -> deque[float]:
        times = self._failures.get(client, deque())
        while times and times[0] <= now - self.window_s:
            times.popleft()
        return times

    def retry_after_s(self, client: str) -> int:
        """0 when `client` may try; else whole seconds until it may."""
        with self._lock:
            now = self._clock()
            times = self._recent(client, now)
            if len(times) < self.max_failures:
                return 0
            return max(1, math.ceil(times[0] + self.window_s - now))

    def record_failure(self, client: str) -> bool:
        """Count one wrong token; True when this failure starts a lock-out."""
        with self._lock:
            now = self._clock()
            times = self._recent(client, now)
            times.append(now)
            self._failures[client] = times
            self._failures.move_to_end(client)
            while len(self._failures) > self._max_clients:
                self._failures.popitem(last=False)
            return len(times) == self.max_failures
