"""The freed heap given back to the OS after a large, passing allocation (a PDF report, a
comparison with the simulation, a streamed download): glibc keeps what Python frees in its arenas,
so without this the web process stays at its largest size for good (a PDF report of a long run
left ~70 MB behind, 240 MB instead of 314 after five). malloc_trim runs in a few milliseconds and
ctypes releases the GIL for it, so the event loop is not held up."""

from __future__ import annotations

import ctypes
import ctypes.util
from functools import cache


@cache
def _malloc_trim():
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc: nothing to trim this way
        return None


def return_freed_heap() -> None:
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
