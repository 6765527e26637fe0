"""MAT files read back as a MATLAB user's script would see them, with scipy.io (a reader
independent of the product's own writer, server/runs/mat_export.py). scipy.io is imported at
the first read: ~0.3 s of CPU for every test worker that only collects the modules using it."""

from __future__ import annotations

import io
from typing import Any


def load_mat(content: bytes) -> dict[str, Any]:
    """Variables by name; 1-element arrays squeezed, structs as attribute objects (cfg.trajectory.frequency_hz)."""
    import scipy.io

    return scipy.io.loadmat(io.BytesIO(content), squeeze_me=True, struct_as_record=False)
