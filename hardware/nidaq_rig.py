"""NidaqRig: the rig on an NI-DAQmx card through the `nidaqmx` package (optional extra `nidaq`).

Tasks (software-timed, one sample per tick, read at the start of every control period as in
the thesis §2.3.4): analog input (both pressure channels), counter input (encoder), digital
output (the valve lines and, where mapped, supply and vent), analog output (an AO used as a
0/5 V digital line, the thesis's DAC0OUT) and digital input (the e-stop contact).

`nidaqmx` is imported lazily so the rest of the lab runs without NI's driver; tests pass a
double of the module (tests/doubles/fake_nidaqmx.py).
"""

from __future__ import annotations

import importlib
import math
import threading
from types import ModuleType

import numpy as np

from hardware.channel_map import ChannelMap, OutputLine
from hardware.interlock import enforce_exclusive
from hardware.owner_lock import OwnerLock
from hardware.rig import Rig, RigReading
from ppam_core.signals import N_SIGNALS, SAFE_SIGNALS, SIGNAL_NAMES


class NidaqUnavailable(RuntimeError):
    pass


def import_nidaqmx() -> ModuleType:
    try:
        return importlib.import_module("nidaqmx")
    except ImportError as exc:
        raise NidaqUnavailable(
            "the nidaq backend needs NI's nidaqmx package and driver: pip install -e '.[nidaq]'"
        ) from exc


class NidaqRig(Rig):
    backend = "nidaq"

    def __init__(self, channel_map: ChannelMap, nidaqmx_module: ModuleType | None = None,
                 claim: OwnerLock | None = None):
        """`claim`: the device's owner lock (hardware.owner_lock.device_lock), released on close."""
        self.map = channel_map
        self._claim = claim
        self.counts_per_rev = channel_map.encoder.counts_per_rev
        self._nx = nidaqmx_module or import_nidaqmx()
        self._lock = threading.Lock()
        self._reading = RigReading()
        self._tasks: list = []
        self._safe = np.array(SAFE_SIGNALS, dtype=np.int64)
        self._out = np.zeros(N_SIGNALS, dtype=np.int64)
        self.closed = False
        try:
            self._open_tasks()
            self.go_safe()
        except BaseException:
            self.close()
            raise

    # -- set-up -----------------------------------------------------------------------------
    def _task(self, name: str):
        task = self._nx.Task(f"ppam_{name}")
        self._tasks.append(task)
        return task

    def _open_tasks(self) -> None:
        c = self._nx.constants
        cm = self.map
        self._ai = self._task("pressure")
        for muscle in (1, 2):
            ch = cm.pressure_for(muscle)
            self._ai.ai_channels.add_ai_voltage_chan(
                cm.qualified(ch.channel), terminal_config=getattr(c.TerminalConfiguration, ch.terminal),
                min_val=ch.range_min_v, max_val=ch.range_max_v,
            )
        self._ci = self._task("encoder")
        enc = cm.encoder
        if enc.kind == "count_edges":
            # the thesis: the clock converter's CLK counted with hardware up/down control
            chan = self._ci.ci_channels.add_ci_count_edges_chan(
                cm.qualified(enc.counter), edge=c.Edge.RISING, initial_count=0,
                count_direction=c.CountDirection.EXTERNAL_SOURCE,
            )
            if enc.source_terminal:
                chan.ci_count_edges_term = enc.source_terminal
            chan.ci_count_edges_dir_term = enc.direction_terminal
        else:
            self._ci.ci_channels.add_ci_ang_encoder_chan(
                cm.qualified(enc.counter), decoding_type=getattr(c.EncoderType, f"X_{enc.decoding[1]}"),
                zidx_enable=enc.z_index, zidx_val=float(enc.z_index_count),
                zidx_phase=c.EncoderZIndexPhase.AHIGH_BHIGH, units=c.AngleUnits.TICKS,
                pulses_per_rev=enc.pulses_per_rev, initial_angle=0.0,
            )
        # Output lines in a fixed order: the 8 valve signals, then supply and vent if mapped.
        outputs: list[tuple[str, OutputLine]] = [(s, cm.valves[s]) for s in SIGNAL_NAMES]
        if cm.supply is not None:
            outputs.append(("supply", cm.supply))
        if cm.vent is not None:
            outputs.append(("vent", cm.vent))
        self._do_names = [n for n, o in outputs if o.kind == "do"]
        self._ao_names = [n for n, o in outputs if o.kind == "ao"]
        self._lines = dict(outputs)
        self._do = None
        if self._do_names:
            self._do = self._task("valves_do")
            for n in self._do_names:
                self._do.do_channels.add_do_chan(cm.qualified(self._lines[n].line),
                                                 line_grouping=c.LineGrouping.CHAN_PER_LINE)
        self._ao = None
        if self._ao_names:
            self._ao = self._task("valves_ao")
            for n in self._ao_names:
                o = self._lines[n]
                self._ao.ao_channels.add_ao_voltage_chan(
                    cm.qualified(o.line), min_val=min(o.on_v, o.off_v), max_val=max(o.on_v, o.off_v))
        self._di = None
        if cm.estop is not None:
            self._di = self._task("estop")
            self._di.di_channels.add_di_chan(cm.qualified(cm.estop.line), line_grouping=c.LineGrouping.CHAN_PER_LINE)
        self._do_values = [False] * len(self._do_names)
        self._ao_values = [0.0] * len(self._ao_names)
        self._index = {n: i for i, n in enumerate(SIGNAL_NAMES)}
        for task in self._tasks:
            task.start()

    # -- the Rig interface -------------------------------------------------------------------------
    def read(self) -> RigReading:
        r = self._reading
        volts = self._ai.read()
        r.ai_volts[0] = volts[0]
        r.ai_volts[1] = volts[1]
        raw = self._ci.read()
        count = int(round(raw))
        bits = self.map.encoder.counter_bits
        if self.map.encoder.kind == "count_edges" and count >= 1 << (bits - 1):
            count -= 1 << bits  # an up/down register below zero wraps around
        r.encoder_count = count
        if self._di is not None:
            level = bool(self._di.read())
            r.estop = (not level) if self.map.estop.active_low else level
        r.timestamp_s = _now_s()
        r.omega_rad_s = math.nan  # a card measures no velocity
        return r

    def write(self, signals: np.ndarray, supply: bool, vent: bool) -> None:
        with self._lock:
            self._out[:] = signals
            enforce_exclusive(self._out)
            self._write_locked(self._out, supply, vent)

    def _value(self, name: str, signals: np.ndarray, supply: bool, vent: bool) -> bool:
        if name == "supply":
            return supply
        if name == "vent":
            return vent
        return bool(signals[self._index[name]])

    def _write_locked(self, signals: np.ndarray, supply: bool, vent: bool) -> None:
        if self._do is not None:
            vals = self._do_values
            for i, n in enumerate(self._do_names):
                vals[i] = self._value(n, signals, supply, vent)
            self._do.write(vals if len(vals) > 1 else vals[0])
        if self._ao is not None:
            vals_ao = self._ao_values
            for i, n in enumerate(self._ao_names):
                o = self._lines[n]
                vals_ao[i] = o.on_v if self._value(n, signals, supply, vent) else o.off_v
            self._ao.write(vals_ao if len(vals_ao) > 1 else vals_ao[0])

    def go_safe(self) -> None:
        with self._lock:
            self._write_locked(self._safe, False, True)

    def close(self) -> None:
        """Safe state first, then stop and release every task, even if one of them fails."""
        if self.closed:
            return
        self.closed = True
        try:
            if getattr(self, "_do", None) is not None or getattr(self, "_ao", None) is not None:
                self.go_safe()
        finally:
            for task in reversed(self._tasks):
                try:
                    task.stop()
                except Exception:  # noqa: BLE001 - release the rest regardless
                    pass
                try:
                    task.close()
                except Exception:  # noqa: BLE001
                    pass
            self._tasks.clear()
            if self._claim is not None:
                self._claim.release()


def _now_s() -> float:
    import time

    return time.perf_counter()
