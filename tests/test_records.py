"""The record layout (ppam_core/records.py): named columns with units, the same offline and on a rig."""

import numpy as np

from ppam_core.config import load_config
from ppam_core.records import COL, COLUMN_SPECS, COLUMNS
from ppam_core.simulate import simulate


def test_every_column_has_a_unit_and_pressures_say_gauge():
    assert len(set(COLUMNS)) == len(COLUMNS) == len(COLUMN_SPECS)
    assert all(c.unit for c in COLUMN_SPECS)
    assert all(c.unit == "bar gauge" for c in COLUMN_SPECS if c.name.endswith("_bar"))


def test_true_and_used_velocity_are_two_columns_that_differ_only_with_real_sensors():
    ideal = simulate(load_config(None, ["run.duration_s=1", "energy.start_s=0"]))
    assert np.array_equal(ideal.column("omega_rad_s"), ideal.column("omega_used_rad_s"))
    real = simulate(load_config(None, ["run.duration_s=1", "energy.start_s=0", "sensors.ideal=false"])).records
    true_v, used_v = real[:, COL["omega_rad_s"]], real[:, COL["omega_used_rad_s"]]
    # the controller's velocity is the filtered encoder difference (4.6-4.9): close, lagging, not equal
    assert not np.array_equal(true_v, used_v)
    assert np.corrcoef(true_v[100:], used_v[100:])[0, 1] > 0.9
