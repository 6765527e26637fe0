"""The pressure sensors as the controller sees them: the CPC100AFC's noise and accuracy (L794,
"an accuracy of about 20 mbar") and the card's converter (§2.3.2, §2.3.4).

The nominal chain (volts = offset + sensitivity * p_abs, read over the card's input range) is
defined here once: the channel maps' defaults (hardware/channel_map.py) and the simulated rig's
sensors (hardware/sim_rig.py) take it, and the offline simulation converts the converter's
step to bar with it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ppam_core.jit import kernel

NOMINAL_OFFSET_V = 0.25  # volts at 0 bar abs
NOMINAL_SENSITIVITY_V_PER_BAR = 0.7
NOMINAL_RANGE_V = (0.0, 10.0)  # the card's input range for the pressure channels
_OFFSET_STREAM = 7919  # the accuracy offsets' generator stream, apart from any noise stream


class PressureSensorParams(NamedTuple):
    """What stands between a muscle's pressure and the controller's reading (SPEC §1 units: bar)."""

    active: bool = False  # any of the below in effect
    noise_bar: float = 0.0  # white noise, standard deviation
    offset1_bar: float = 0.0  # each sensor's fixed error, drawn once per run (`accuracy_offsets_bar`)
    offset2_bar: float = 0.0
    lsb_bar: float = 0.0  # the converter's step in bar; 0 = an ideal converter
    zero_bar: float = 0.0  # the pressure read as the input range's lower end (the converter's code 0)
    seed: int = 0


def adc_lsb_v(bits: int, range_v: tuple[float, float] = NOMINAL_RANGE_V) -> float:
    """The converter's step: its input range over 2^bits codes."""
    return (range_v[1] - range_v[0]) / (1 << bits)


def accuracy_offsets_bar(accuracy_mbar: float, seed: int) -> tuple[float, float]:
    """Each sensor's fixed error for one run, uniform within +-accuracy (the datasheet's bound),
    from a generator seeded apart from the noise's."""
    if accuracy_mbar <= 0.0:
        return 0.0, 0.0
    o1, o2 = np.random.default_rng((seed, _OFFSET_STREAM)).uniform(-accuracy_mbar, accuracy_mbar, 2) * 1e-3
    return float(o1), float(o2)


def pressure_sensor_params(noise_mbar: float, accuracy_mbar: float, adc_bits: int | None,
                           seed: int) -> PressureSensorParams:
    o1, o2 = accuracy_offsets_bar(accuracy_mbar, seed)
    lsb = 0.0 if adc_bits is None else adc_lsb_v(adc_bits) / NOMINAL_SENSITIVITY_V_PER_BAR
    zero = (NOMINAL_RANGE_V[0] - NOMINAL_OFFSET_V) / NOMINAL_SENSITIVITY_V_PER_BAR
    active = noise_mbar > 0.0 or accuracy_mbar > 0.0 or adc_bits is not None
    return PressureSensorParams(active, noise_mbar * 1e-3, o1, o2, lsb, zero, seed)


@kernel(inline="always")
def _splitmix64(x):
    """SplitMix64's output function (Steele, Lea and Flood, OOPSLA 2014): a 64-bit hash."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@kernel(inline="always")
def _unit(seed: int, k: int, stream: int) -> float:
    """A uniform number in (0, 1) of (seed, sample, stream): counter-based, so a sample's noise
    does not depend on what else was drawn (a lockstep lane gets its own simulation's noise)."""
    x = _splitmix64(_splitmix64(np.uint64(seed)) + np.uint64(4 * k + stream))
    return (float(x >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@kernel(inline="always")
def white_noise(seed: int, k: int, sensor: int) -> float:
    """A standard normal number for sample k of sensor 0 or 1 (Box-Muller)."""
    u1 = _unit(seed, k, 2 * sensor)
    u2 = _unit(seed, k, 2 * sensor + 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@kernel(inline="always")
def converted(p_bar: float, sp: PressureSensorParams) -> float:
    """A pressure through the converter: the nearest of its codes (an ideal one when lsb is 0)."""
    if sp.lsb_bar <= 0.0:
        return p_bar
    return sp.zero_bar + math.floor((p_bar - sp.zero_bar) / sp.lsb_bar + 0.5) * sp.lsb_bar


@kernel(inline="always")
def measured_pressures_bar(sp: PressureSensorParams, k: int, p1_bar: float, p2_bar: float) -> tuple[float, float]:
    """Sample k's readings of the two absolute pressures: p + the sensor's offset + white noise,
    through the converter."""
    m1 = p1_bar + sp.offset1_bar + sp.noise_bar * white_noise(sp.seed, k, 0)
    m2 = p2_bar + sp.offset2_bar + sp.noise_bar * white_noise(sp.seed, k, 1)
    return converted(m1, sp), converted(m2, sp)
