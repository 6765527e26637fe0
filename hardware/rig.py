"""The one hardware interface at the signal level (in the spirit of ros2_control's hardware
interface): read the raw inputs, write the valve signals, go safe, close.

Every rig — simulated or a DAQ card — speaks counts and volts; turning them into an angle and
pressures (encoder zero, calibration) and deciding what is safe (interlocks) happen above it,
identically for all rigs.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

N_PRESSURE_CHANNELS = 2  # muscle 1, muscle 2


class CardWatchdogExpired(RuntimeError):
    """The card's own watchdog timer expired: the loop did not reset it in time, and the card
    drove every valve line to its safe level by itself."""


@dataclass(slots=True)
class RigReading:
    """One read of the raw inputs. Rigs refill one instance per tick (no allocation in the loop).

    omega_rad_s is NaN unless the rig really knows the velocity (only the simulated rig does;
    it is what `sensors.ideal = true` means there).
    """

    timestamp_s: float = 0.0
    encoder_count: int = 0
    ai_volts: np.ndarray = field(default_factory=lambda: np.zeros(N_PRESSURE_CHANNELS))
    estop: bool = False
    omega_rad_s: float = math.nan


class Rig(ABC):
    """read -> (controller) -> write, once per tick; go_safe from any thread at any time."""

    backend: str = "abstract"
    measures_velocity: bool = False  # only a simulated rig knows the true velocity
    # A real plant moves on while the loop is late, so sustained missed deadlines trip it
    # (loop.overrun_trip); a simulated plant advances one period per tick whatever the wall
    # clock does, so there they are counted and reported only.
    plant_follows_wall_clock: bool = True
    counts_per_rev: int = 4096
    # "hwtsp": the card's sample clock paces the loop (start_sample_clock / wait_for_sample /
    # stop_sample_clock); "software": the loop's own deadline clock does
    timing: str = "software"
    # a regulator that holds both muscles at a known pressure (`hold_reference_pressures`): the
    # simulated rig's stand-in for the operator's reference gauge during `ppam calibrate`
    has_reference_regulator: bool = False
    # Between runs a monitor reads the rig and holds the valves closed this often: the card's
    # e-stop input and an overpressure (a stuck valve) are acted on within 20 ms.
    idle_period_s: float = 0.02
    # Calls made so far from Python into compiled kernels (the simulated rig's plant) and into the
    # card's driver: the executor reports them per tick (loop.kernel_calls_per_tick,
    # loop.driver_calls_per_tick), the cost a tick pays at the language boundaries.
    kernel_calls: int = 0
    driver_calls: int = 0
    has_driver: bool = False  # a card: its driver calls per tick are a loop figure

    # the card's own watchdog timer (s), or None: armed while a program runs on the executor,
    # reset by the loop's writes; the card makes the rig safe by itself if they stop
    card_watchdog_s: float | None = None

    def arm_card_watchdog(self) -> None:  # noqa: B027 - optional hook
        """Start the card's watchdog timer (rigs that have one); each write() resets it."""

    def disarm_card_watchdog(self) -> None:  # noqa: B027 - optional hook
        """Stop the card's watchdog timer; raises CardWatchdogExpired if it expired unreported
        (its expiration is cleared first: the lines stay at their safe levels until written)."""

    def start_sample_clock(self, period_s: float) -> None:
        """hwtsp rigs: sample (and update the outputs) on the card's clock at 1/period_s."""
        raise NotImplementedError(f"{self.backend} rig has no hardware sample clock")

    def wait_for_sample(self) -> bool:
        """hwtsp rigs: block until the next sample is in; True if the driver reported it late."""
        raise NotImplementedError(f"{self.backend} rig has no hardware sample clock")

    def stop_sample_clock(self) -> None:  # noqa: B027 - optional hook
        """hwtsp rigs: back to on-demand (software-timed) I/O."""

    def late_since_wait(self) -> bool:
        """hwtsp rigs: whether a clocked read or write since the last wait_for_sample came late
        (then cleared). The next wait reports it; the loop asks here after its last tick."""
        return False

    def assist_hand_swing(self, target_rad: float, move_s: float = 1.0) -> bool:
        """The rig check's hand-moved swing: a real rig needs a person (False); a simulated rig
        moves its pendulum itself (True)."""
        return False

    def configure_period(self, period_s: float) -> None:  # noqa: B027 - optional hook
        """The loop's tick period; a simulated rig advances its plant by it on each write."""

    def prepare_run(self, cfg) -> None:  # noqa: B027 - optional hook
        """Called before each experiment with its ExperimentConfig (a simulated rig resets its plant)."""

    @abstractmethod
    def read(self) -> RigReading:
        """Sample the encoder, the pressure channels and the e-stop input now."""

    @abstractmethod
    def write(self, signals: np.ndarray, supply: bool, vent: bool) -> None:
        """Set the 8 valve signals (0/1) and, where mapped, the supply and vent valves."""

    @abstractmethod
    def go_safe(self) -> None:
        """Inlets closed, every exhaust open, supply closed, vent open. Must be thread-safe."""

    @abstractmethod
    def close(self) -> None:
        """Go safe and release the hardware."""

    def accumulators(self) -> np.ndarray | None:
        """Measured air (kg) and exergy (J) so far in the plant layout, or None (then estimated)."""
        return None
