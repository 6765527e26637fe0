"""Long-lived processes' heap, kept out of garbage collection once loaded."""

from __future__ import annotations

import gc


def freeze_loaded_heap() -> None:
    """What a process has loaded by now (numba, pydantic, our kernels: ~160 000 objects) lives as
    long as it does: frozen, no later collection walks it (a full one took 70 ms, the
    interpreter's at exit ~0.3 s of CPU), and a child forked afterwards keeps those pages shared."""
    gc.collect()
    gc.freeze()
