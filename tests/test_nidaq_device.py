"""The card path against a real or NI-simulated device (`pytest -m nidaq`; deselected by
default). Every test skips, with the reason, without NI-DAQmx or without the device; docs/rig.md
says how to create a simulated PCIe-6321 on Linux (`nidaqmxconfig --import`).
PPAM_NIDAQ_MAP names the channel map (default pcie6321_scb68a)."""

import os
import time

import numpy as np
import pytest

from hardware.channel_map import ChannelMap, load_channel_map

pytestmark = pytest.mark.nidaq
pytest.importorskip("nidaqmx", reason="the nidaqmx package is not installed")
import nidaqmx  # noqa: E402
import nidaqmx.errors  # noqa: E402
import nidaqmx.system  # noqa: E402

from hardware.device_check import check_device  # noqa: E402
from hardware.nidaq_rig import NidaqRig  # noqa: E402
from hardware.rig import CardWatchdogExpired  # noqa: E402


@pytest.fixture
def channel_map() -> ChannelMap:
    cm = load_channel_map(os.environ.get("PPAM_NIDAQ_MAP", "pcie6321_scb68a"))
    try:
        names = nidaqmx.system.System.local().devices.device_names
    except nidaqmx.errors.Error as exc:
        pytest.skip(f"no NI-DAQmx driver: {str(exc).splitlines()[0]}")
    if cm.device not in names:
        pytest.skip(f"no device {cm.device} (NI-DAQmx sees {names or 'none'}): import a simulated one "
                    "(docs/rig.md, nidaqmxconfig --import) or set PPAM_NIDAQ_MAP")
    return cm


def test_the_device_matches_the_channel_map(channel_map):
    rows = check_device(channel_map, nidaqmx)
    assert all(r["pass"] for r in rows), [r for r in rows if not r["pass"]]


def test_the_rig_opens_reads_runs_on_the_sample_clock_and_closes_safe(channel_map):
    rig = NidaqRig(channel_map)
    try:
        assert rig.read().ai_volts.shape == (2,)
        rig.write(np.zeros(8, dtype=np.int64), True, False)
        if rig.timing == "hwtsp":
            rig.start_sample_clock(0.002)
            late = []
            for _ in range(50):
                late.append(rig.wait_for_sample())
                rig.read()
                rig.write(np.zeros(8, dtype=np.int64), True, False)
            assert rig.missed_samples == sum(late)
            rig.write(np.array([1, 0, 0, 0, 1, 0, 0, 0]), True, False)
    finally:
        rig.close()  # stops the clock first, writes the safe pattern on demand, reads it back


def test_the_cards_watchdog_timer_vents_a_rig_whose_loop_stops_and_is_cleared_on_disarm(channel_map):
    if channel_map.card_watchdog_s is None:
        pytest.skip(f"the channel map '{channel_map.name}' uses no card watchdog timer")
    rig = NidaqRig(channel_map)
    try:
        rig.arm_card_watchdog()
        rig.write(np.zeros(8, dtype=np.int64), True, False)
        time.sleep(channel_map.card_watchdog_s * 1.5)  # no reset: the card's timer expires
        with pytest.raises(CardWatchdogExpired):
            rig.write(np.zeros(8, dtype=np.int64), True, False)
        rig.disarm_card_watchdog()
        rig.write(np.zeros(8, dtype=np.int64), True, False)  # accepted again once cleared
    finally:
        rig.close()
