"""The encoder's index pulse (L806ff; L1467: "reset the encoder counter when the pendulum passes
through his reference angle"): a miscount lasts until the next crossing of the index, on the
simulated rig (sensors.encoder_index) and on the card (the counter's Z index, faked)."""

from __future__ import annotations

import math

from doubles.fake_nidaqmx import FakeNidaqmx

from hardware.channel_map import load_channel_map
from hardware.nidaq_rig import NidaqRig
from hardware.sim_rig import SimRig
from ppam_core import plant as pl
from ppam_core.config import load_config

MISCOUNT = 37


def _counts_after_a_miscount(encoder_index: bool) -> list[tuple[int, int]]:
    """(read, true) counts at 5 deg, after a miscount at 5 deg, at 2 deg, past the index at -3 deg,
    and after a second miscount at -3 deg."""
    rig = SimRig(load_config(None, [f"sensors.encoder_index={str(encoder_index).lower()}"]))
    out = []

    def at(deg: float) -> None:
        rig.plant.y[pl.THETA] = math.radians(deg)
        out.append((rig.read().encoder_count, round(math.radians(deg) / (2 * math.pi) * 4096)))

    at(5.0)
    rig.faults.encoder_offset_counts += MISCOUNT
    at(5.0)
    at(2.0)
    at(-3.0)
    rig.faults.encoder_offset_counts += MISCOUNT
    at(-3.0)
    return out


def test_on_the_simulated_rig_a_miscount_is_corrected_at_the_next_index():
    (r0, t0), (r1, t1), (r2, t2), (r3, t3), (r4, t4) = _counts_after_a_miscount(True)
    assert r0 == t0
    assert (r1 - t1, r2 - t2) == (MISCOUNT, MISCOUNT)  # not yet past the reference angle
    assert r3 == t3  # past it: the absolute count again
    assert r4 - t4 == MISCOUNT  # a later miscount lasts until the next crossing


def test_without_the_index_a_miscount_stays():
    counts = _counts_after_a_miscount(False)
    assert [r - t for r, t in counts] == [0, MISCOUNT, MISCOUNT, MISCOUNT, 2 * MISCOUNT]


def _card(z_index: bool) -> tuple[FakeNidaqmx, NidaqRig]:
    cm = load_channel_map("modern_x_series")
    cm = cm.model_copy(update={"encoder": cm.encoder.model_copy(update={"z_index": z_index})})
    fake = FakeNidaqmx("PCIe-6321")
    fake.inputs.update({"Dev1/ai0": 1.0, "Dev1/ai1": 1.0, "Dev1/ctr0": 0.0, "Dev1/port1/line2": True})
    return fake, NidaqRig(cm, nidaqmx_module=fake)


def test_on_the_card_the_z_index_reloads_the_counter_and_corrects_a_miscount():
    fake, rig = _card(True)
    (ci,) = fake.task("ppam_encoder").channels
    assert ci.options["zidx_enable"] is True and ci.options["zidx_val"] == 0.0
    fake.turn_encoder("Dev1/ctr0", 200, miscount_ticks=5)
    assert rig.read().encoder_count == 205
    fake.turn_encoder("Dev1/ctr0", -100)  # through the index at the reference angle
    assert rig.read().encoder_count == -100


def test_on_the_card_without_the_z_index_a_miscount_stays():
    fake, rig = _card(False)
    assert fake.task("ppam_encoder").channels[0].options["zidx_enable"] is False
    fake.turn_encoder("Dev1/ctr0", 200, miscount_ticks=5)
    fake.turn_encoder("Dev1/ctr0", -100)
    assert rig.read().encoder_count == -95
