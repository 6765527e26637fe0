"""SCHED_FIFO for the threads that must run when asked: the real-time loop, the e-stop
listener, the deadman; and the CPU wake-up latency the loop holds while a program drives the rig.
Standard library only, so that the web process can import what uses it."""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from contextlib import contextmanager

DEFAULT_RT_PRIORITY = 20
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
DEFAULT_CPU_LATENCY_US = 0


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


def cpu_latency_us() -> int | None:
    """The CPU wake-up latency the loop asks for while it drives the rig: $PPAM_CPU_LATENCY_US,
    default 0 (idle CPUs poll rather than halt); "off" = do not ask."""
    value = os.environ.get("PPAM_CPU_LATENCY_US", str(DEFAULT_CPU_LATENCY_US)).strip().lower()
    if value == "off":
        return None
    try:
        return max(0, int(value))
    except ValueError:
        return None


@contextmanager
def cpu_latency_held(latency_us: int | None = None, device: str = CPU_LATENCY_DEVICE) -> Iterator[int | None]:
    """A PM QoS request that no idle CPU sleeps deeper than `latency_us` (default
    cpu_latency_us()), held while inside, as cyclictest holds one: a halted CPU, a virtual one
    above all, wakes from a 2 ms sleep with cold caches, and the tick after it computes 2-4 times
    longer (tests/bench, docs/performance.md). The kernel drops the request when the file is
    closed, also when the process dies. Yields the latency held, or None (not asked, or not
    permitted: the device is root's)."""
    latency_us = cpu_latency_us() if latency_us is None else latency_us
    fd = None
    if latency_us is not None:
        try:
            fd = os.open(device, os.O_WRONLY)
            os.write(fd, struct.pack("i", latency_us))
        except OSError:
            if fd is not None:
                os.close(fd)
            fd = None
    try:
        yield None if fd is None else latency_us
    finally:
        if fd is not None:
            os.close(fd)
