"""SCHED_FIFO for the threads that must run when asked: the real-time loop, the e-stop
listener, the deadman. Standard library only, so that the web process can import what uses it."""

from __future__ import annotations

import os
from contextlib import contextmanager

DEFAULT_RT_PRIORITY = 20


def rt_priority() -> int:
    """SCHED_FIFO priority for the loop thread: $PPAM_RT_PRIORITY, default 20; 0 = do not ask."""
    try:
        return max(0, min(99, int(os.environ.get("PPAM_RT_PRIORITY", DEFAULT_RT_PRIORITY))))
    except ValueError:
        return 0


@contextmanager
def elevated_priority(prio: int | None = None):
    """The calling thread on SCHED_FIFO `prio` (default rt_priority()) where the OS allows it,
    restored afterwards. Yields the policy obtained ("SCHED_FIFO <prio>" or "SCHED_OTHER")."""
    prio = rt_priority() if prio is None else prio
    previous = None
    policy = "SCHED_OTHER"
    if prio and hasattr(os, "sched_setscheduler"):
        try:
            previous = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))  # 0 = this thread
            policy = f"SCHED_FIFO {prio}"
        except (OSError, PermissionError):
            previous = None  # not permitted: run at normal priority
    try:
        yield policy
    finally:
        if previous is not None:
            try:
                os.sched_setscheduler(0, previous[0], previous[1])
            except OSError:
                pass
