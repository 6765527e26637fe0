"""MAT-file export of one run (scipy.io.savemat, MATLAB 5 format: MATLAB and Octave read it).

One variable per channel (column vectors named as the CSV columns, kp/kd/ki included), `gains`
(one row per change: t_s, kp, kd, ki), the configuration twice:
`config_toml` (text, exact) and `config` (a struct of structs, for `config.trajectory.frequency_hz`
in MATLAB), plus `summary` when the run has one and `run_id`/`status`.
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
import scipy.io

from server.runs.document import RunDocument
from server.runs.export import GAIN_COLUMNS, config_toml, gain_schedule, gains_at


def _matlab_struct(value: Any) -> Any:
    """Dicts to nested structs; None (not representable) to an empty array; lists of dicts to cell arrays."""
    if isinstance(value, dict):
        return {k: _matlab_struct(v) for k, v in value.items()}
    if value is None:
        return np.zeros((0, 0))
    if isinstance(value, list):
        if value and all(isinstance(v, dict) for v in value):
            cell = np.empty((len(value), 1), dtype=object)
            for i, v in enumerate(value):
                cell[i, 0] = _matlab_struct(v)
            return cell
        return np.asarray(value)
    return value


def mat_bytes(doc: RunDocument) -> bytes:
    variables: dict[str, Any] = {name: doc.column(name).reshape(-1, 1) for name in doc.columns}
    schedule = gain_schedule(doc.config, doc.events)
    gains = gains_at(schedule, doc.rows[:, 0])
    for i, name in enumerate(GAIN_COLUMNS):
        variables[name] = gains[:, i].reshape(-1, 1)
    variables["gains"] = schedule
    variables["config_toml"] = config_toml(doc.config)
    variables["config"] = _matlab_struct(doc.config.model_dump(exclude_none=True))
    variables["run_id"] = doc.id
    variables["status"] = doc.status
    if doc.summary:
        # JSON round trip: plain floats/str only, the shape savemat understands.
        variables["summary"] = _matlab_struct(json.loads(json.dumps(doc.summary, default=float)))
    buf = io.BytesIO()
    scipy.io.savemat(buf, variables, do_compression=True, long_field_names=True, oned_as="column")
    return buf.getvalue()
