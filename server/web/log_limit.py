"""Log lines rate-limited per source line: a fault repeated thousands of times a second (a flood
of bad requests, an accept loop out of descriptors) must not fill the disk with the same
traceback. Each (logger, message template) passes `burst` times per `window_s`; what is held
back is counted and reported by the next line of that template that passes.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable

BURST = 5
WINDOW_S = 60.0
MAX_TEMPLATES = 1000


class RateLimitedLog(logging.Filter):
    def __init__(self, burst: int = BURST, window_s: float = WINDOW_S, clock: Callable[[], float] = time.monotonic):
        super().__init__()
        self.burst, self.window_s, self._clock = burst, window_s, clock
        self._seen: OrderedDict[tuple[str, str], tuple[float, int, int]] = OrderedDict()  # start, passed, held
        self._lock = threading.Lock()
        self.suppressed = 0

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, str(record.msg))
        now = self._clock()
        with self._lock:
            start, passed, held = self._seen.get(key, (now, 0, 0))
            if now - start >= self.window_s:
                start, passed = now, 0
            if passed >= self.burst:
                self._seen[key] = (start, passed, held + 1)
                self.suppressed += 1
                return False
            self._seen[key] = (start, passed + 1, 0)
            self._seen.move_to_end(key)
            while len(self._seen) > MAX_TEMPLATES:
                self._seen.popitem(last=False)
        if held:
            record.msg = f"{record.msg} [{held} more like this held back in the last {self.window_s:g} s]"
        return True


def limit_handlers(loggers: Iterable[logging.Logger], limiter: RateLimitedLog | None = None) -> RateLimitedLog:
    """Put one limiter on every handler of these loggers (records that propagate pass through it too)."""
    limiter = limiter or RateLimitedLog()
    for logger in loggers:
        for handler in logger.handlers:
            if limiter not in handler.filters:
                handler.addFilter(limiter)
    return limiter
