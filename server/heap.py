"""Long-lived processes' heap: kept out of garbage collection once loaded, and what a passing
allocation freed given back to the OS."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
from functools import cache


def freeze_loaded_heap() -> None:
    """What a process has loaded by now (numba, pydantic, our kernels: ~160 000 objects) lives as
    long as it does: frozen, no later collection walks it (a full one took 70 ms, the
    interpreter's at exit ~0.3 s of CPU), and a child forked afterwards keeps those pages shared."""
    gc.collect()
    gc.freeze()


@cache
def _malloc_trim():
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc: nothing to trim this way
        return None


def return_freed_heap() -> None:
    """After a large, passing allocation (a PDF report, a comparison with the simulation, a streamed
    download): glibc keeps what Python frees in its arenas, so without this the web process stays
    at its largest size for good (a PDF report of a long run left ~70 MB behind, 240 MB instead of
    314 after five). malloc_trim takes a few milliseconds and ctypes releases the GIL for it, so
    the event loop is not held up."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
