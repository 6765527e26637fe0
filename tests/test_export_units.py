"""Every downloaded column says its unit, pressures say gauge or abs, and the gains have theirs:
the CSV header, the MAT file's `units` and `descriptions`, the MCAP schemas."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest
from mat_reader import load_mat
from mcap.reader import make_reader

from ppam_core.config import ExperimentConfig, with_updates
from ppam_core.records import COLUMNS
from ppam_core.signals import SIGNAL_NAMES
from ppam_core.simulate import simulate
from server.runs.document import RunDocument
from server.runs.export import GAIN_COLUMNS, csv_column_names, csv_text, gain_schedule, with_gains
from server.runs.mat_export import mat_bytes
from server.runs.mcap_export import mcap_bytes

PRESSURE_COLUMNS = ("p1_bar", "p2_bar", "p1_des_bar", "p2_des_bar")


@pytest.fixture(scope="module")
def doc() -> RunDocument:
    cfg = with_updates(ExperimentConfig(), {"run": {"duration_s": 1.0}, "energy": {"start_s": 0.5}})
    rows = simulate(cfg).records
    return RunDocument(id=3, status="done", backend="sim", created="2024-01-01T00:00:00.000",
                       ended="2024-01-01T00:00:01.000", config=cfg, rows=rows,
                       events=[{"id": 1, "t_s": 0.5, "wall": "2024-01-01T00:00:00.500", "kind": "set_gains",
                                "detail": {"kp": 300.0, "kd": 30.0, "ki": 2.0, "tick": 250}}])


@pytest.fixture(scope="module")
def csv_rows(doc: RunDocument) -> list[list[str]]:
    rows = with_gains(doc.rows, gain_schedule(doc.config, doc.events))
    return list(csv.reader(io.StringIO(csv_text(COLUMNS + GAIN_COLUMNS, rows))))


def test_csv_header_gives_every_column_its_unit_in_brackets(csv_rows) -> None:
    header = csv_rows[0]
    assert all(cell.endswith("]") and " [" in cell for cell in header), header
    assert header[0] == "t_s [s]" and "theta_rad [rad]" in header and "omega_used_rad_s [rad/s]" in header
    assert "ps_nm [N m]" in header and all(f"{name} [0/1]" in header for name in SIGNAL_NAMES)


def test_csv_pressures_say_gauge(csv_rows) -> None:
    header = csv_rows[0]
    for name in PRESSURE_COLUMNS:
        assert f"{name} [bar gauge]" in header


def test_csv_gains_carry_their_units(csv_rows) -> None:
    assert csv_rows[0][-3:] == ["kp [1/s^2]", "kd [1/s]", "ki [1/s^3]"]
    kp = np.array([float(r[-3]) for r in csv_rows[1:]])
    assert set(kp.tolist()) == {400.0, 300.0}


def test_csv_names_read_back_without_their_units(csv_rows) -> None:
    assert tuple(csv_column_names(csv_rows[0])) == COLUMNS + GAIN_COLUMNS
    assert csv_column_names(["t_s", "p1_bar"]) == ["t_s", "p1_bar"]  # a header without units reads the same


@pytest.fixture(scope="module")
def mat(doc: RunDocument) -> dict:
    return load_mat(mat_bytes(doc))


def test_mat_units_name_every_column_pressures_gauge_and_gains(mat) -> None:
    units = mat["units"]
    assert sorted(units._fieldnames) == sorted(COLUMNS + GAIN_COLUMNS)
    for name in PRESSURE_COLUMNS:
        assert getattr(units, name) == "bar gauge"
    assert (units.kp, units.kd, units.ki) == ("1/s^2", "1/s", "1/s^3")
    assert units.t_s == "s" and units.theta_rad == "rad"


def test_mat_descriptions_say_what_every_variable_holds_with_its_unit(mat) -> None:
    described = mat["descriptions"]
    variables = {k for k in mat if not k.startswith("__")}
    assert variables == set(described._fieldnames), variables ^ set(described._fieldnames)
    assert described.p1_bar == "pressure in muscle 1 (bar gauge)"
    assert described.kp.endswith("(1/s^2)") and described.ki.endswith("(1/s^3)")


def test_mat_gains_table_names_its_columns_with_units(mat) -> None:
    assert list(mat["gains_columns"]) == ["t_s [s]", "kp [1/s^2]", "kd [1/s]", "ki [1/s^3]"]
    assert mat["gains"].tolist() == [[0.0, 400.0, 40.0, 0.0], [0.5, 300.0, 30.0, 2.0]]


def test_mcap_pressure_schema_says_bar_gauge(doc: RunDocument) -> None:
    reader = make_reader(io.BytesIO(mcap_bytes(doc)))
    schemas = {s.name: json.loads(s.data) for s in reader.get_summary().schemas.values()}
    props = schemas["ppam.pressures"]["properties"]
    assert all("(bar gauge)" in props[name]["description"] for name in PRESSURE_COLUMNS)
