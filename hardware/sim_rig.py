"""SimRig: the ppam_core plant behind encoder counts and sensor volts, with fault injection.

Sim time is tied to the loop's tick: every write() issues the valve signals and advances the
plant by the loop period (they take effect after the configured 1 ms valve delay, as in the
offline simulator), and read() samples the state the plant has reached. So a run on the
simulated rig is the offline simulation seen through a data-acquisition card: quantised angle,
per-channel offset/sensitivity and seeded noise on the pressures, with the configured sensors'
noise, accuracy and converter (sensors.pressure_noise_mbar, pressure_accuracy_mbar, adc_bits)
and, with sensors.encoder_index, the encoder's index re-zeroing the count. Same seed, same run.

Fault hooks (for the interlock, reliability and rig-check tests): stuck-open or stuck-closed
valve signals, swapped valve lines, an open-wire pressure sensor, encoder miscounts (a jump), a
reversed encoder, a leak per muscle, a held e-stop input and a one-off stall of the next read.
`assist_hand_swing` is the operator's hand of the rig check's encoder step, simulated.

With a `PlantTruth` (`--truth TRUTH.toml`) the plant runs the truth's model values instead of
the configured ones; the run's controller, its initial pressures (the delta-p unit's, computed
with the configured model) and everything the service reports keep the configured model.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from hardware.rig import Rig, RigReading
from ppam_core import plant as pl
from ppam_core.config import ExperimentConfig
from ppam_core.iso6358 import std_l_min_bar_to_m3_s_pa
from ppam_core.params import ResolvedParams, plant_params, resolve
from ppam_core.pneumatics import ideal_gas_mass_kg
from ppam_core.sensors import NOMINAL_OFFSET_V, NOMINAL_SENSITIVITY_V_PER_BAR, accuracy_offsets_bar, adc_lsb_v
from ppam_core.signals import N_SIGNALS, SAFE_SIGNALS
from ppam_core.sim_plant import PlantBinding, sim_write, sim_write_kernel
from ppam_core.simulate import initial_plant_state
from ppam_core.truth import PlantTruth
from ppam_core.valve_model import apply_leak

NOISE_BLOCK = 65536  # noise samples drawn at once, so no tick allocates


@dataclass(frozen=True)
class SensorModel:
    """The amplified CPC100AFC: volts = offset + sensitivity * p_abs_bar + noise. The run's
    configuration adds to it (`for_run`): sensors.pressure_noise_mbar, pressure_accuracy_mbar and
    adc_bits."""

    offset_v: float = NOMINAL_OFFSET_V
    sensitivity_v_per_bar: float = NOMINAL_SENSITIVITY_V_PER_BAR
    noise_v: float = 0.002  # the amplifier's, ~3 mbar rms
    adc_lsb_v: float = 0.0  # converter step; 20 / 4096 = the AT-MIO-16E-10's 12 bits on +-10 V (0 = ideal)

    def for_run(self, noise_mbar: float, offset_bar: float, adc_bits: int | None) -> SensorModel:
        """This sensor with the configured sensor noise (independent of the amplifier's: the
        variances add), its fixed error of this run (`accuracy_offsets_bar`) and the card's
        converter over the nominal input range."""
        s = self.sensitivity_v_per_bar
        return dataclasses.replace(
            self, noise_v=math.hypot(self.noise_v, s * noise_mbar * 1e-3), offset_v=self.offset_v + s * offset_bar,
            adc_lsb_v=self.adc_lsb_v if adc_bits is None else adc_lsb_v(adc_bits))


OPEN_WIRE_V = 0.02  # an NRSE input with its signal wire cut sits near the sense ground


@dataclass
class SimRigFaults:
    stuck_open: set[int] = field(default_factory=set)  # signal indices forced open
    stuck_closed: set[int] = field(default_factory=set)  # signal indices that never open
    swapped_lines: list[tuple[int, int]] = field(default_factory=list)  # (i, j): signal i drives valve j and back
    open_wire: set[int] = field(default_factory=set)  # muscles (1, 2) whose sensor wire is cut
    encoder_offset_counts: int = 0  # accumulated miscounts added to every read (sensors.encoder_index: until the index)
    encoder_reversed: bool = False  # A and B (or the up/down line) swapped: counts run backwards
    leak_c_std_l_min_bar: list[float] = field(default_factory=lambda: [0.0, 0.0])  # per muscle
    estop_input: bool = False
    stall_next_read_s: float = 0.0  # the next read() blocks this long (a stalled driver)

    def any_valve(self) -> bool:
        return bool(self.stuck_open or self.stuck_closed or self.swapped_lines)


class SimRig(Rig):
    backend = "sim"
    measures_velocity = True
    plant_follows_wall_clock = False  # sim time moves with the ticks: a late tick is only late
    has_reference_regulator = True
    # Nothing physical to protect: at 20 Hz instead of 50 the idle monitor's thread takes 1.35 %
    # of a core instead of 2.3 % (measured on a small VM, where a tick after a sleep costs ~0.4 ms
    # of CPU, five times the same tick run back to back).
    idle_period_s = 0.05

    def __init__(self, cfg: ExperimentConfig | None = None, seed: int = 0,
                 sensors: tuple[SensorModel, SensorModel] = (SensorModel(), SensorModel()),
                 period_s: float = 0.002, truth: PlantTruth | None = None):
        self.seed = seed
        self.truth = truth
        self.sensors = sensors
        self.faults = SimRigFaults()
        self.period_s = period_s
        self._lock = threading.Lock()  # go_safe may come from the watchdog thread
        self._commanded = np.zeros(N_SIGNALS, dtype=np.int64)
        self._faulted = np.zeros(N_SIGNALS, dtype=np.int64)  # the commanded signals through the valve faults
        self._safe = np.array(SAFE_SIGNALS, dtype=np.int64)
        self._reading = RigReading()
        self._hand: tuple[float, float, float, float] | None = None  # (t0_s, from_rad, to_rad, move_s)
        self.supply = False
        self.vent = True
        self.closed = False
        self.prepare_run(cfg or ExperimentConfig())

    # -- set-up ---------------------------------------------------------------------------
    def prepare_run(self, cfg: ExperimentConfig, rp: ResolvedParams | None = None) -> None:
        """The plant of this configuration at the experiment's initial state (SPEC §6); the noise
        restarts from the seed, so the same configuration gives the same run."""
        rp = rp or resolve(cfg)
        self._hand = None
        valve_delay_s = cfg.model.pneumatics.valve_delay_s
        if self.truth is not None:
            plant_cfg = self.truth.plant_config(cfg)
            rp = ResolvedParams(plant_params(plant_cfg), rp.controller, rp.step_s, rp.substeps, rp.delay_steps)
            valve_delay_s = plant_cfg.model.pneumatics.valve_delay_s
        self.counts_per_rev = cfg.sensors.encoder_counts_per_rev
        se = cfg.sensors
        offsets = accuracy_offsets_bar(se.pressure_accuracy_mbar, self.seed)
        self.run_sensors = tuple(s.for_run(se.pressure_noise_mbar, o, se.adc_bits)
                                 for s, o in zip(self.sensors, offsets, strict=True))
        self.encoder_index = se.encoder_index
        self._last_count: int | None = None
        self._rad_per_count = 2.0 * math.pi / self.counts_per_rev
        self.plant = pl.Plant(rp.plant, initial_plant_state(cfg, rp), rp.step_s, valve_delay_s)
        self._bound = PlantBinding(self.plant)  # the plant's parameters converted once, not on every write
        self._n_steps = int(round(self.period_s / self.plant.step_s))
        self._rng = np.random.default_rng(self.seed)
        self._noise = np.empty((NOISE_BLOCK, 2))
        self._refill_noise()
        # Load the write's and the leak's kernels here (a cold numba cache after a model change
        # costs seconds), not on the first tick inside a watched loop.
        apply_leak(self.plant.y.copy(), rp.plant.pneu, rp.plant.joint, 0.0, 0.0, self.period_s)
        sim_write(PlantBinding(pl.Plant(rp.plant, self.plant.y, rp.step_s, 0.0)), self._commanded, True, False, 0,
                  0.0, 0.0, self.period_s)

    @property
    def _effective(self) -> np.ndarray:
        """The signals the plant was last issued (through the faults and the supply and vent valves)."""
        return self._bound.eff

    def configure_period(self, period_s: float) -> None:
        self.period_s = period_s
        self._n_steps = int(round(period_s / self.plant.step_s))

    def _refill_noise(self) -> None:
        self._noise[:, 0] = self._rng.normal(0.0, self.run_sensors[0].noise_v, NOISE_BLOCK)
        self._noise[:, 1] = self._rng.normal(0.0, self.run_sensors[1].noise_v, NOISE_BLOCK)
        self._noise_i = 0

    # -- the Rig interface -----------------------------------------------------------------
    def read(self) -> RigReading:
        if self.faults.stall_next_read_s > 0.0:
            stall, self.faults.stall_next_read_s = self.faults.stall_next_read_s, 0.0
            time.sleep(stall)
        # Python floats (ndarray.item), not numpy scalars: the same doubles, in a fraction of the
        # code a tick runs after its sleep, with cold caches
        y = self.plant.y
        r = self._reading
        r.timestamp_s = self.plant.t_s
        count = int(math.floor(y.item(pl.THETA) / self._rad_per_count + 0.5))
        if self.encoder_index:
            self._index_reset(count)
        r.encoder_count = (-count if self.faults.encoder_reversed else count) + self.faults.encoder_offset_counts
        if self._noise_i >= NOISE_BLOCK:
            self._refill_noise()
        i = self._noise_i
        self._noise_i = i + 1
        s1, s2 = self.run_sensors
        v1 = s1.offset_v + s1.sensitivity_v_per_bar * y.item(pl.P1) * 1e-5 + self._noise.item(i, 0)
        v2 = s2.offset_v + s2.sensitivity_v_per_bar * y.item(pl.P2) * 1e-5 + self._noise.item(i, 1)
        if s1.adc_lsb_v > 0.0:
            v1 = round(v1 / s1.adc_lsb_v) * s1.adc_lsb_v
        if s2.adc_lsb_v > 0.0:
            v2 = round(v2 / s2.adc_lsb_v) * s2.adc_lsb_v
        r.ai_volts[0] = v1
        r.ai_volts[1] = v2
        if self.faults.open_wire:
            for muscle in self.faults.open_wire:
                r.ai_volts[muscle - 1] = OPEN_WIRE_V
        r.estop = self.faults.estop_input
        r.omega_rad_s = y.item(pl.OMEGA)
        return r

    def _index_reset(self, count: int) -> None:
        """The index pulse at the reference angle (count 0): crossing it between two reads resets
        the counter to the absolute count, so the miscounts accumulated so far are gone (L1467)."""
        last, self._last_count = self._last_count, count
        if last is not None and (last < 0) != (count < 0):
            self.faults.encoder_offset_counts = 0

    def write(self, signals: np.ndarray, supply: bool, vent: bool) -> None:
        with self._lock:
            self._commanded[:] = signals
            self.supply, self.vent = supply, vent
            self._advance()

    def go_safe(self) -> None:
        """Latch the safe outputs now; the plant sees them from the next advance on (sim time
        only moves with the loop's ticks)."""
        with self._lock:
            self._commanded[:] = self._safe
            self.supply, self.vent = False, True

    def close(self) -> None:
        self.go_safe()
        self.closed = True

    def accumulators(self) -> np.ndarray:
        return self.plant.y[pl.AIR_IN1:pl.EXERGY_EX2 + 1]

    # -- plant ------------------------------------------------------------------------------
    def _advance(self) -> None:
        """One kernel call (ppam_core/sim_plant.py): the signals through the supply and vent
        valves, the plant advanced one period, the injected leak. Valve faults and the hand of
        the rig check (test and bring-up paths) are applied around it in Python."""
        f = self.faults
        issued = self._commanded
        if f.any_valve():
            issued = self._faulted
            issued[:] = self._commanded
            for i, j in f.swapped_lines:
                issued[i], issued[j] = self._commanded[j], self._commanded[i]
            for i in f.stuck_open:
                issued[i] = 1
            for i in f.stuck_closed:
                issued[i] = 0
        c1, c2 = f.leak_c_std_l_min_bar
        leak1 = std_l_min_bar_to_m3_s_pa(c1) if c1 > 0.0 else 0.0
        leak2 = std_l_min_bar_to_m3_s_pa(c2) if c2 > 0.0 else 0.0
        hand = self._hand is not None
        # the hand moves the pendulum after the plant's step and before the leak
        b = self._bound
        sim_write_kernel(b.prm, b.y, b.active, b.eff, issued, b.delay_steps, b.step_s, self.supply, self.vent,
                         self._n_steps, 0.0 if hand else leak1, 0.0 if hand else leak2, self.period_s)
        self.kernel_calls += 1
        self.plant.t_s += self._n_steps * self.plant.step_s
        if hand:
            self._hand_step()
            if leak1 > 0.0 or leak2 > 0.0:
                apply_leak(self.plant.y, self.plant.prm.pneu, self.plant.prm.joint, leak1, leak2, self.period_s)
                self.kernel_calls += 1

    # -- the rig check's hand ------------------------------------------------------------------
    def assist_hand_swing(self, target_rad: float, move_s: float = 1.0) -> bool:
        """The operator's hand, simulated: from where the pendulum is, to rest at 0, then to
        target_rad, hold, back to 0, and let go at rest (a hand is far stronger than the muscles;
        each move is a half-cosine of move_s, each hold move_s/2)."""
        with self._lock:
            self._hand = (self.plant.t_s, float(self.plant.y[pl.THETA]), float(target_rad), float(move_s))
        return True

    def _hand_step(self) -> None:
        t0, start, target, move = self._hand
        hold = 0.5 * move
        # segments: start -> 0, hold, 0 -> target, hold, target -> 0, hold
        segments = ((start, 0.0, move), (0.0, 0.0, hold), (0.0, target, move), (target, target, hold),
                    (target, 0.0, move), (0.0, 0.0, hold))
        t = self.plant.t_s - t0
        y = self.plant.y
        for a, b, dur in segments:
            if t <= dur:
                u = t / dur
                y[pl.THETA] = a + (b - a) * 0.5 * (1.0 - math.cos(math.pi * u))
                y[pl.OMEGA] = (b - a) * 0.5 * math.pi / dur * math.sin(math.pi * u)
                return
            t -= dur
        y[pl.THETA], y[pl.OMEGA] = 0.0, 0.0
        self._hand = None

    # -- calibration reference ---------------------------------------------------------------
    def hold_reference_pressures(self, p1_abs_bar: float, p2_abs_bar: float) -> None:
        """Put both muscles at known pressures, as the lab's reference regulator and gauge do
        for a calibration (air mass from the ideal gas law at 293 K)."""
        with self._lock:
            y = self.plant.y
            for k, p_bar in enumerate((p1_abs_bar, p2_abs_bar)):
                volume = pl.muscle_geometry(y[pl.THETA], self.plant.prm.joint, k + 1)[3]
                self.kernel_calls += 1
                y[pl.P1 + k] = p_bar * 1e5
                y[pl.M1 + k] = ideal_gas_mass_kg(p_bar * 1e5, volume)
            y[pl.OMEGA] = 0.0
