"""MAT-file export of one run (MATLAB 5 format: MATLAB, Octave and scipy.io.loadmat read it).

One variable per channel (column vectors named as the CSV columns, kp/kd/ki included), `gains`
(one row per change: t_s, kp, kd, ki; its columns named with units in `gains_columns`), the
configuration twice: `config_toml` (text, exact) and `config` (a struct of structs, for
`config.trajectory.frequency_hz` in MATLAB), plus `summary` when the run has one and
`run_id`/`status`. `units` (a struct: `units.p1_bar` is 'bar gauge', `units.kp` '1/s^2') gives
every column's unit, and `descriptions` says in words what every variable holds, unit included.
docs/dashboard.md ("Downloads") lists the layout.

Written incrementally, so that a download holds one batch of samples, not the run (a 600 s run
at 1 ms is 96 MB of samples): a MAT v5 file is a 128-byte header followed by independent data
elements, and a channel's element (an uncompressed n x 1 double matrix) has a size known from
the sample count alone, so its tag is written first and its values streamed after it, batch by
batch. The small variables (config, summary, ids, units) are written by scipy.io.savemat into a
buffer whose header is the file's header and whose elements follow the channels.
"""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from ppam_core.config import ExperimentConfig
from ppam_core.records import COLUMNS
from server.runs.document import RunDocument
from server.runs.export import GAIN_COLUMNS, column_spec, config_toml, csv_header, gain_schedule, with_gains

# MAT v5 data types and array class (MATLAB "MAT-File Format", Table 1-1 and 1-3)
MI_INT8, MI_INT32, MI_UINT32, MI_DOUBLE, MI_MATRIX = 1, 5, 6, 9, 14
MX_DOUBLE_CLASS = 6
HEADER_BYTES = 128
EXPORTED_COLUMNS = COLUMNS + GAIN_COLUMNS  # what a run's MAT file holds as column vectors
GAIN_TABLE_COLUMNS = ("t_s", *GAIN_COLUMNS)
# what the non-column variables hold, for `descriptions`
VARIABLE_DESCRIPTIONS = {
    "gains": "the gain schedule, one row per change (columns in gains_columns): the configured gains "
             "from t_s = 0, then each change from the run time it took effect",
    "gains_columns": "the columns of gains, name [unit]",
    "config_toml": "the run's configuration as TOML text (exact)",
    "config": "the run's configuration as a struct of structs (config.trajectory.frequency_hz)",
    "summary": "the run's energy, tracking and loop summary (names carry their units: exergy_in_j, rms_error_deg)",
    "run_id": "the run's id in runs.sqlite",
    "status": "the run's status when the file was written: running, done, aborted or failed",
    "units": "every column's unit, by column name",
    "descriptions": "what every variable holds, unit included",
}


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


def column_descriptions(columns: tuple[str, ...]) -> dict[str, str]:
    return {name: f"{column_spec(name).description} ({column_spec(name).unit})" for name in columns}


def small_variables_mat(run_id: int, status: str, config: ExperimentConfig, summary: dict | None,
                        gains: np.ndarray, columns: tuple[str, ...] = EXPORTED_COLUMNS) -> bytes:
    """A complete MAT file of the run's non-sample variables (its header is reused); `gains` is
    the run's gain schedule (export.gain_schedule), `columns` the column vectors the file holds."""
    described = {**column_descriptions(columns), **VARIABLE_DESCRIPTIONS}
    if not summary:
        del described["summary"]
    variables: dict[str, Any] = {
        "gains": gains,
        "gains_columns": np.array(csv_header(GAIN_TABLE_COLUMNS), dtype=object),
        "units": {name: column_spec(name).unit for name in columns},
        "descriptions": described,
        "config_toml": config_toml(config),
        "config": _matlab_struct(config.model_dump(exclude_none=True)),
        "run_id": run_id,
        "status": status,
    }
    if summary:
        # JSON round trip: plain floats/str only, the shape savemat understands.
        variables["summary"] = _matlab_struct(json.loads(json.dumps(summary, default=float)))
    import scipy.io  # here, not at import: the web process would load scipy.sparse at every start

    buf = io.BytesIO()
    scipy.io.savemat(buf, variables, do_compression=True, long_field_names=True, oned_as="column")
    return buf.getvalue()


def _name_element(name: str) -> bytes:
    raw = name.encode("ascii")
    if len(raw) <= 4:  # "small data element": size and type share one 4-byte tag
        return struct.pack("<I", (len(raw) << 16) | MI_INT8) + raw.ljust(4, b"\0")
    padded = raw.ljust(-(-len(raw) // 8) * 8, b"\0")
    return struct.pack("<II", MI_INT8, len(raw)) + padded


def column_header(name: str, n_rows: int) -> bytes:
    """miMATRIX tag and sub-elements of an n x 1 double column, up to the tag of its values."""
    body = (struct.pack("<IIII", MI_UINT32, 8, MX_DOUBLE_CLASS, 0)
            + struct.pack("<IIii", MI_INT32, 8, n_rows, 1)
            + _name_element(name)
            + struct.pack("<II", MI_DOUBLE, 8 * n_rows))
    return struct.pack("<II", MI_MATRIX, len(body) + 8 * n_rows) + body


def mat_chunks(small_mat: bytes, columns: tuple[str, ...], n_rows: int,
               batches: Callable[[], Iterable[np.ndarray]]) -> Iterator[bytes]:
    """The MAT file in pieces: header, one element per column (values from one pass over
    `batches()`, which yields (rows, len(columns)) arrays totalling `n_rows`), small variables."""
    yield small_mat[:HEADER_BYTES]
    for j, name in enumerate(columns):
        yield column_header(name, n_rows)
        written = 0
        for rows in batches():
            part = np.ascontiguousarray(rows[:, j], dtype="<f8")
            written += part.shape[0]
            yield part.tobytes()
        if written != n_rows:  # the header promised n_rows: a shorter file would be unreadable
            raise RuntimeError(f"column {name}: {written} rows read, {n_rows} announced")
    yield small_mat[HEADER_BYTES:]


def mat_bytes(doc: RunDocument) -> bytes:
    schedule = gain_schedule(doc.config, doc.events)
    columns = tuple(doc.columns) + GAIN_COLUMNS
    small = small_variables_mat(doc.id, doc.status, doc.config, doc.summary, schedule, columns)
    return b"".join(mat_chunks(small, columns, doc.rows.shape[0], lambda: [with_gains(doc.rows, schedule)]))
