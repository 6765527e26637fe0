"""The card against its channel map before anything opens (hardware/device_check.py and the
first rows of `ppam rig-check --backend nidaq`), on the recorder's modelled devices (TEST
DOUBLE, tests/doubles/fake_nidaqmx.py)."""

import json

from doubles.fake_nidaqmx import FakeNidaqmx

import hardware.nidaq_rig
from hardware.channel_map import load_channel_map, parse_channel_map
from hardware.device_check import check_device
from server.cli.main import main


def failing(rows):
    return {r["name"]: r["detail"] for r in rows if not r["pass"]}


def _modern(old, new):
    text = load_channel_map.__globals__["MAPS_DIR"].joinpath("modern_x_series.toml").read_text()
    assert old in text
    return parse_channel_map(text.replace(old, new))


def test_the_shipped_x_series_maps_pass_on_a_pcie_6321_and_6323():
    for product in ("PCIe-6321", "PCIe-6323"):
        for name in ("modern_x_series", "pcie6321_scb68a"):
            rows = check_device(load_channel_map(name), FakeNidaqmx(product))
            assert not failing(rows), (product, name)
            assert rows[-1]["name"] == "sample clock (/Dev1/ai/SampleClock)"


def test_a_card_of_another_product_type_is_named_with_what_the_map_is_for():
    rows = check_device(load_channel_map("thesis_at_mio_16e_10"), FakeNidaqmx("PCIe-6321"))
    assert failing(rows)["device Dev1"] == "a PCIe-6321, but the channel map 'thesis AT-MIO-16E-10' is written for AT-MIO-16E-10"
    assert "/Dev1/P0.6" in failing(rows)["encoder (Dev1/ctr0)"]  # the E-series up/down terminal


def test_no_such_device_says_what_ni_daqmx_sees():
    fake = FakeNidaqmx()
    fake.device_present = False
    (row,) = check_device(load_channel_map(), fake)
    assert not row["pass"] and "NI-DAQmx has no device Dev1 (it sees none)" in row["detail"]


def test_each_missing_channel_a_bad_range_and_static_valve_lines_are_said_in_words():
    cm = _modern('channel = "ai1"', 'channel = "ai21"')
    rows = failing(check_device(cm, FakeNidaqmx("PCIe-6321")))
    assert rows == {"pressure 2 (Dev1/ai21)": "the PCIe-6321 has no analog input Dev1/ai21"}
    rows = failing(check_device(_modern("range_max_v = 10.0", "range_max_v = 20.0"), FakeNidaqmx()))
    assert "range 0 to 20 V is not one the PCIe-6321 measures (-10 to 10 V, -5 to 5 V" in rows["pressure 1 (Dev1/ai0)"]
    rows = failing(check_device(_modern('"port0/line7"', '"port2/line7"'), FakeNidaqmx()))
    assert "cannot hardware-time Dev1/port2/line7 (static lines only)" in rows["sample clock (/Dev1/ai/SampleClock)"]
    rows = failing(check_device(_modern('timing = "hwtsp"', 'timing = "hwtsp"\nsample_clock = "/Dev1/NoClock"'),
                                FakeNidaqmx()))
    assert rows == {"sample clock (/Dev1/NoClock)": "the PCIe-6321 has no terminal /Dev1/NoClock to route to the counter "
                                                    "and the valve lines"}


def test_rig_check_on_the_card_checks_the_device_first_and_runs_no_step_when_it_does_not_match(
        tmp_path, monkeypatch, capsys):
    fake = FakeNidaqmx("AT-MIO-16E-10")
    monkeypatch.setattr(hardware.nidaq_rig, "import_nidaqmx", lambda: fake)
    rc = main(["rig-check", "--backend", "nidaq", "--yes", "--data", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 1
    assert "FAIL  device Dev1" in out and "written for PCIe-6321 or PCIe-6323" in out and "no step was run" in out
    assert fake.tasks == []  # nothing opened, no line driven
    rc = main(["rig-check", "--backend", "nidaq", "--yes", "--json", "--data", str(tmp_path)])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 1 and doc["pass"] is False and doc["checks"][0]["name"] == "device Dev1"
