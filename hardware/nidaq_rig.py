"""NidaqRig: the rig on an NI-DAQmx card through NI's `nidaqmx` package (1.x).

Tasks: analog input (both pressure channels), counter input (encoder), digital output (the
8 valve lines), analog output (an AO used as a 0/5 V digital line, the thesis's DAC0OUT),
and two static tasks: the supply and vent valves (written only when they change, and on
every go_safe) and the e-stop input.

Timing (the channel map's `timing`):
- "hwtsp" (default; PCIe/PXIe X-series): during a run or a valve test the AI task runs
  hardware-timed single point at the loop's rate and the counter, valve DO and AO tasks are
  clocked from its sample clock (`/Dev1/ai/SampleClock`). The card paces the loop:
  `wait_for_sample()` is DAQmxWaitForNextSampleClock on the AI task (hardware/daqmx_c.py) and
  returns its isLate flag. Lateness as NI documents it: the wait reports missed clocks (its
  late errors converted to warnings, so the task runs on), Report Missed Samples makes the
  counter's read report them too, and the warm-up iterations (100 by default, during which
  the driver reports nothing) are set to 0. A late status on any clocked task (analog,
  counter, valve output) is a missed sample, counted once per tick; never a failure.
  Between runs (the idle monitor) every task is on-demand (software-timed).
- "software" (USB X-series, or any device without HWTSP): on-demand reads and writes paced
  by the loop's own deadline clock.

Safe on every exit: close() first stops the sample clock (a hardware-timed write would only
come out at a clock edge that never comes once the task stops), then writes the safe pattern
on demand, reads the valve lines back and only then clears the tasks. The DO lines are set
not to tristate, so they keep driving the safe pattern after the tasks are cleared and after
the process exits (until the card loses power; the power-up state is the card's and the valve
driver board's: docs/rig.md).

The card's watchdog timer (the channel map's `card_watchdog_s`, X-series): a watchdog timer task
whose expiration states are the safe levels of every valve line, the supply and the vent. It runs
while a program runs on the executor (`arm_card_watchdog` .. `disarm_card_watchdog`); write()
resets it every tenth of its timeout. If the loop stops writing for longer (the process frozen,
hung in the driver, starved), the card drives the safe pattern by itself and ignores writes until
the expiration is cleared; the next write then raises `CardWatchdogExpired`, which trips the
interlock, and disarming clears the expiration. Between programs (a kernel compiling, a run being
stored) it is stopped and the lines hold what was last written.

Per tick: one AI read, one counter read, one DO write, plus one AO write and one e-stop read
where mapped — all through the stream readers/writers with shape checks off (a shape check is
a driver query per call); `driver_calls` counts them (loop.driver_calls_per_tick). A late read
or write after a tick's wait is reported by the next wait; the last tick's, which no wait
follows, by `late_since_wait` (the loop asks it after the last tick). Besides the interlock's
gate, the card applies the exclusivity rule itself to every write: the last guard before the
valve lines.

Every driver error becomes a `NidaqError` of one line: the channel (or task) and NI's message
with its status code. Without NI's driver, `NidaqUnavailable`. `nidaqmx` is imported lazily so
the rest of the lab runs without it; tests pass the real package with its C layer replaced by
a recorder (tests/doubles/fake_nidaqmx.py).
"""

from __future__ import annotations

import importlib
import math
import threading
import time
from types import ModuleType

import numpy as np

from hardware.channel_map import ChannelMap, OutputLine
from hardware.daqmx_c import LATE_CODES, DaqmxC, DaqmxCError, loaded_library
from hardware.interlock import enforce_exclusive
from hardware.owner_lock import OwnerLock
from hardware.rig import CardWatchdogExpired, Rig, RigReading
from ppam_core.signals import N_SIGNALS, SAFE_SIGNALS, SIGNAL_NAMES

SAFE_SUPPLY_VENT = (False, True)  # the safe state's supply (closed) and vent (open)
NEEDS_DAQMX = ("the nidaq backend needs NI-DAQmx: NI's driver (ni.com/downloads, Linux or Windows) and its "
               "Python package (pip install -e '.[nidaq]')")
MAX_LATE_RETRIES = 3  # late reads in a row: the loop cannot keep up, an error (the loop trips, the rig goes safe)
# DO.Tristate refused as a property this device does not have (AttributeNotSupportedInTaskContext,
# SpecifiedAttrNotValid): its lines then keep driving after a task ends anyway, DAQmx's default
NO_TRISTATE_PROPERTY = frozenset({-200452, -200233})


class NidaqError(RuntimeError):
    """A driver error in one line: what it concerned, NI's message and the DAQmx status code."""


class NidaqUnavailable(NidaqError):
    """NI's driver or its Python package is not installed."""


def import_nidaqmx() -> ModuleType:
    try:
        module = importlib.import_module("nidaqmx")
        for sub in ("constants", "errors", "stream_readers", "stream_writers", "system", "_lib"):
            importlib.import_module(f"nidaqmx.{sub}")
    except ImportError as exc:
        raise NidaqUnavailable(NEEDS_DAQMX) from exc
    return module


def driver_message(exc: BaseException) -> str:
    """NI's message on one line: its first paragraph, then the paragraphs that name what it is
    about (channel, terminal, device, values; not the task name or status code, which we give)."""
    first, *rest = str(exc).strip().split("\n\n")
    details = [", ".join(" ".join(line.split()) for line in p.splitlines())
               for p in rest if ":" in p and not p.lstrip().startswith(("Task Name", "Status Code"))]
    text = " ".join([" ".join(first.split()), *details])
    code = getattr(exc, "error_code", None)
    return f"{text} (DAQmx {code})" if code is not None else text


class NidaqRig(Rig):
    backend = "nidaq"
    has_driver = True

    def __init__(self, channel_map: ChannelMap, nidaqmx_module: ModuleType | None = None,
                 claim: OwnerLock | None = None):
        """`claim`: the device's owner lock (hardware.owner_lock.device_lock), released on close."""
        self.map = channel_map
        self.timing = channel_map.timing
        self._claim = claim
        self.counts_per_rev = channel_map.encoder.counts_per_rev
        self._nx = nidaqmx_module or import_nidaqmx()
        self._lock = threading.Lock()
        self._reading = RigReading()
        self._tasks: list = []
        self._names: dict[int, str] = {}  # id(task) -> its name (Task.name would be a driver call)
        self._safe = np.array(SAFE_SIGNALS, dtype=np.int64)
        self._out = np.zeros(N_SIGNALS, dtype=np.int64)
        self._index = {n: i for i, n in enumerate(SIGNAL_NAMES)}
        # every attribute close() and go_safe() look at exists before the first driver call
        self._ai = self._ci = self._do = self._ao = self._di = self._static = None
        self._c: DaqmxC | None = None
        self._do_names: list[str] = []
        self._ao_names: list[str] = []
        self._static_names: list[str] = []
        self._lines: dict[str, OutputLine] = {}
        self._static_written: tuple[bool, ...] | None = None
        self._ai_fresh = False
        self._clocked = False
        self._late_pending = False  # a clocked read or write since the last wait came late
        self._timeout_s = 1.0
        self.card_watchdog_s = channel_map.card_watchdog_s
        self._wd = None  # the watchdog timer task
        self._wd_armed = False
        self._wd_expired = False  # seen expired (and reported) since it was armed
        self._wd_reset_s = 0.0  # time.monotonic() of its last reset
        self.missed_samples = 0
        self.opened = False
        self.closed = False
        try:
            self._open_tasks()
            if self.timing == "hwtsp":
                self._c = self._call("loading the NI-DAQmx C library", lambda: DaqmxC(loaded_library(self._nx)))
            self.opened = True
            self.go_safe()
        except BaseException:
            self.close(quiet=True)
            raise

    # -- driver calls ----------------------------------------------------------------------------
    def _fail(self, what: str, exc: BaseException) -> NidaqError:
        if isinstance(exc, self._nx.errors.DaqNotFoundError):
            return NidaqUnavailable(f"{NEEDS_DAQMX} ({driver_message(exc)})")
        return NidaqError(f"nidaq {what}: {driver_message(exc)}")

    def _call(self, what: str, fn, *args, **kwargs):
        """Set-up calls: any driver error becomes one line naming `what`."""
        try:
            return fn(*args, **kwargs)
        except (self._nx.errors.Error, DaqmxCError) as exc:
            raise self._fail(what, exc) from exc

    def _task(self, name: str, what: str):
        task = self._call(what, self._nx.Task, f"ppam_{name}")
        self._tasks.append(task)
        self._names[id(task)] = f"ppam_{name}"
        return task

    def _name(self, task) -> str:
        return self._names[id(task)]

    def _is_late(self, exc: BaseException) -> bool:
        """A late status on a clocked task: a missed sample, not a failure."""
        return self._clocked and getattr(exc, "error_code", None) in LATE_CODES

    # -- set-up -------------------------------------------------------------------------------------
    def _add_do_line(self, task, line: str, what: str) -> None:
        c = self._nx.constants
        chan = self._call(what, task.do_channels.add_do_chan, line, line_grouping=c.LineGrouping.CHAN_PER_LINE)
        try:  # keep driving the last pattern (the safe one, on close) after the task is cleared
            chan.do_tristate = False
        except self._nx.errors.DaqError as exc:
            if exc.error_code not in NO_TRISTATE_PROPERTY:
                raise self._fail(f"{what}: tristate off", exc) from exc

    def _open_tasks(self) -> None:
        c = self._nx.constants
        sr, sw = self._nx.stream_readers, self._nx.stream_writers
        cm = self.map
        q = cm.qualified
        self._ai = self._task("pressure", "pressure task")
        for muscle in (1, 2):
            ch = cm.pressure_for(muscle)
            self._call(f"{q(ch.channel)} (muscle {muscle} pressure)", self._ai.ai_channels.add_ai_voltage_chan,
                       q(ch.channel), terminal_config=getattr(c.TerminalConfiguration, ch.terminal),
                       min_val=ch.range_min_v, max_val=ch.range_max_v)
        self._ci = self._task("encoder", "encoder task")
        enc = cm.encoder
        what = f"{q(enc.counter)} (encoder)"
        if enc.kind == "count_edges":
            # the thesis: the clock converter's CLK counted with hardware up/down control
            chan = self._call(what, self._ci.ci_channels.add_ci_count_edges_chan, q(enc.counter), edge=c.Edge.RISING,
                              initial_count=0, count_direction=c.CountDirection.EXTERNAL_SOURCE)
            if enc.source_terminal:
                self._call(f"{what} source {enc.source_terminal}", setattr, chan, "ci_count_edges_term", enc.source_terminal)
            self._call(f"{what} up/down {enc.direction_terminal}", setattr, chan, "ci_count_edges_dir_term",
                       enc.direction_terminal)
        else:
            self._call(what, self._ci.ci_channels.add_ci_ang_encoder_chan, q(enc.counter),
                       decoding_type=getattr(c.EncoderType, f"X_{enc.decoding[1]}"), zidx_enable=enc.z_index,
                       zidx_val=float(enc.z_index_count), zidx_phase=c.EncoderZIndexPhase.AHIGH_BHIGH,
                       units=c.AngleUnits.TICKS, pulses_per_rev=enc.pulses_per_rev, initial_angle=0.0)
        # The 8 valve signals on DO lines and/or AOs; supply and vent on a static DO task.
        for s in SIGNAL_NAMES:
            self._lines[s] = cm.valves[s]
        self._do_names = [s for s in SIGNAL_NAMES if cm.valves[s].kind == "do"]
        self._ao_names = [s for s in SIGNAL_NAMES if cm.valves[s].kind == "ao"]
        if self._do_names:
            self._do = self._task("valves_do", "valve DO task")
            for n in self._do_names:
                line = q(self._lines[n].line)
                self._add_do_line(self._do, line, f"{line} ({n})")
        if self._ao_names:
            self._ao = self._task("valves_ao", "valve AO task")
            for n in self._ao_names:
                o = self._lines[n]
                self._call(f"{q(o.line)} ({n})", self._ao.ao_channels.add_ao_voltage_chan, q(o.line),
                           min_val=min(o.on_v, o.off_v), max_val=max(o.on_v, o.off_v))
        static = [(n, o) for n, o in (("supply", cm.supply), ("vent", cm.vent)) if o is not None]
        if static:
            self._static = self._task("supply_vent", "supply/vent task")
            for n, o in static:
                self._lines[n] = o
                self._static_names.append(n)
                self._add_do_line(self._static, q(o.line), f"{q(o.line)} ({n})")
        if cm.estop is not None:
            self._di = self._task("estop", "e-stop task")
            self._call(f"{q(cm.estop.line)} (e-stop)", self._di.di_channels.add_di_chan, q(cm.estop.line),
                       line_grouping=c.LineGrouping.CHAN_PER_LINE)
        # stream readers/writers, shape checks off: they would query the driver on every call
        self._ai_reader = sr.AnalogMultiChannelReader(self._ai.in_stream)
        self._ci_reader = sr.CounterReader(self._ci.in_stream)
        self._ai_buf = np.zeros(2)
        readers = [self._ai_reader, self._ci_reader]
        writers = []
        self._readback: list[tuple[object, object, np.ndarray, list[str]]] = []  # (task, reader, buffer, signals)
        if self._do is not None:
            self._do_writer = sw.DigitalMultiChannelWriter(self._do.out_stream, auto_start=False)
            self._do_buf = np.zeros(len(self._do_names), dtype=bool)
            writers.append(self._do_writer)
            self._readback.append((self._do, sr.DigitalMultiChannelReader(self._do.in_stream),
                                   np.zeros(len(self._do_names), dtype=bool), self._do_names))
        if self._ao is not None:
            self._ao_writer = sw.AnalogMultiChannelWriter(self._ao.out_stream, auto_start=False)
            self._ao_buf = np.zeros(len(self._ao_names))
            writers.append(self._ao_writer)
        if self._static is not None:
            self._static_writer = sw.DigitalMultiChannelWriter(self._static.out_stream, auto_start=False)
            self._static_buf = np.zeros(len(self._static_names), dtype=bool)
            writers.append(self._static_writer)
            self._readback.append((self._static, sr.DigitalMultiChannelReader(self._static.in_stream),
                                   np.zeros(len(self._static_names), dtype=bool), self._static_names))
        if self._di is not None:
            self._di_reader = sr.DigitalMultiChannelReader(self._di.in_stream)
            self._di_buf = np.zeros(1, dtype=bool)
            readers.append(self._di_reader)
        for rw in readers + writers + [r for _, r, _, _ in self._readback]:
            rw.verify_array_shape = False
        for task in self._tasks:
            self._call(f"starting task {self._name(task)}", task.start)
        if cm.card_watchdog_s is not None:
            self._open_watchdog(cm.card_watchdog_s)

    def _safe_levels(self) -> dict[str, bool]:
        """Each output's line level in the safe state (inlets and supply closed, exhausts and vent open)."""
        safe = dict(zip((*SIGNAL_NAMES, "supply", "vent"), (*(bool(v) for v in SAFE_SIGNALS), *SAFE_SUPPLY_VENT),
                        strict=True))
        return {n: self._level(n, safe[n]) for n in self._lines}

    def _open_watchdog(self, timeout_s: float) -> None:
        """The watchdog timer task, created stopped; expiration states: the safe levels."""
        c, q = self._nx.constants, self.map.qualified
        self._wd = self._call("card watchdog timer", self._nx.system.WatchdogTask, self.map.device, "ppam_watchdog",
                              timeout=timeout_s)
        self._tasks.append(self._wd)
        self._names[id(self._wd)] = "ppam_watchdog"
        levels = self._safe_levels()
        states = [self._nx.system.DOExpirationState(q(self._lines[n].line), c.Level.HIGH if level else c.Level.LOW)
                  for n, level in levels.items()]
        self._call(f"card watchdog timer: expiration states of {self._lines_what(list(levels))}",
                   self._wd.cfg_watchdog_do_expir_states, states)

    # -- the card's watchdog timer --------------------------------------------------------------------
    def arm_card_watchdog(self) -> None:
        if self._wd is None or self._wd_armed:
            return
        with self._lock:
            self._call("starting the card watchdog timer", self._wd.start)
            self._wd_armed, self._wd_expired, self._wd_reset_s = True, False, time.monotonic()

    def _expired_message(self, since_s: float) -> str:
        return (f"the card's watchdog timer expired: the loop did not reset it for {since_s:.2f} s (its timeout is "
                f"{self.card_watchdog_s:g} s), and the card drove the valve lines to their safe levels")

    def _beat_watchdog(self, now_s: float) -> None:
        """write()'s part: an expiry already seen raises again; else the timer is reset every tenth
        of its timeout. Only this rig resets it, so after a gap near the timeout it asks the card
        whether it expired meanwhile."""
        since_s = now_s - self._wd_reset_s
        if self._wd_expired:
            raise CardWatchdogExpired(self._expired_message(since_s))
        if since_s < 0.1 * self.card_watchdog_s:
            return
        if since_s > 0.9 * self.card_watchdog_s:
            self.driver_calls += 1
            if self._call("card watchdog timer: expired?", lambda: self._wd.expired):
                self._wd_expired = True
                raise CardWatchdogExpired(self._expired_message(since_s))
        self.driver_calls += 1
        self._call("card watchdog timer: reset", self._wd.reset_timer)
        self._wd_reset_s = now_s

    def disarm_card_watchdog(self) -> None:
        if not self._wd_armed:
            return
        self._wd_armed = False
        with self._lock:
            since_s = time.monotonic() - self._wd_reset_s
            expired = self._wd_expired or self._call("card watchdog timer: expired?", lambda: self._wd.expired)
            if expired:
                self._call("card watchdog timer: clear its expiration", self._wd.clear_expiration)
            self._call("stopping the card watchdog timer", self._wd.stop)
        if expired and not self._wd_expired:
            raise CardWatchdogExpired(self._expired_message(since_s))

    # -- hardware-timed single point ---------------------------------------------------------------
    def _clocked_followers(self) -> list:
        """The tasks that sample or update on the AI sample clock (the static ones never do)."""
        return [t for t in (self._ci, self._do, self._ao) if t is not None]

    def _report_lateness(self) -> None:
        """NI's real-time properties, set while the tasks are stopped (not settable while an HWTSP
        task runs): the AI task's wait and the counter's read report every missed clock from the
        first tick (no warm-up), the wait's as a warning (isLate) so that the task runs on; the
        counter's stays an error, which is how nidaqmx lets us see it."""
        c = self._c
        ai = self._ai._handle
        self._call("pressure task: report missed samples", c.report_missed_samples, ai, True)
        self._call("pressure task: late errors to warnings", c.convert_late_errors_to_warnings, ai, True)
        self._call("pressure task: no warm-up iterations", c.set_warmup_iterations, ai, 0)
        ci = self._ci._handle
        self._call("encoder task: report missed samples", c.report_missed_samples, ci, True)
        self._call("encoder task: no warm-up iterations", c.set_warmup_iterations, ci, 0)

    def start_sample_clock(self, period_s: float) -> None:
        """HWTSP at 1/period_s: AI on its own sample clock, counter and valve outputs on the AI's;
        the followers start first so that they see the AI's first clock edge."""
        c = self._nx.constants
        rate = 1.0 / period_s
        self._timeout_s = max(0.05, 10.0 * period_s)
        with self._lock:
            followers = self._clocked_followers()
            for task in [self._ai, *followers]:
                self._call(f"stopping task {self._name(task)}", task.stop)
            self._call("pressure task: sample clock", self._ai.timing.cfg_samp_clk_timing, rate,
                       sample_mode=c.AcquisitionType.HW_TIMED_SINGLE_POINT)
            for task in followers:
                clock = self.map.sample_clock_source
                self._call(f"task {self._name(task)}: sample clock {clock}", task.timing.cfg_samp_clk_timing, rate,
                           source=clock, sample_mode=c.AcquisitionType.HW_TIMED_SINGLE_POINT)
            self._report_lateness()
            for task in [*followers, self._ai]:
                self._call(f"starting task {self._name(task)}", task.start)
            self._clocked, self._ai_fresh, self._late_pending = True, False, False
            self._write_locked(self._out, self._static_written_or_safe())

    def _to_on_demand(self) -> BaseException | None:
        """Every clocked task stopped, on-demand and started again, each even if another fails;
        the first error is returned. Stopping drops a hardware-timed sample not yet clocked out."""
        c = self._nx.constants
        first = None
        self._clocked, self._ai_fresh = False, False
        for task in [self._ai, *self._clocked_followers()]:
            for what, step in ((f"stopping task {self._name(task)}", task.stop),
                               (f"task {self._name(task)}: on-demand timing",
                                lambda t=task: setattr(t.timing, "samp_timing_type", c.SampleTimingType.ON_DEMAND)),
                               (f"starting task {self._name(task)}", task.start)):
                try:
                    self._call(what, step)
                except NidaqError as exc:
                    first = first or exc
        return first

    def stop_sample_clock(self) -> None:
        """Back to on-demand (software-timed) I/O, for the idle monitor; the valves as they were
        asked to be, now written on demand."""
        if not self._clocked:
            return
        with self._lock:
            first = self._to_on_demand()
            self._write_locked(self._out, self._static_written_or_safe())
        if first is not None:
            raise first

    def wait_for_sample(self) -> bool:
        """Block until the sample clock's next edge (DAQmxWaitForNextSampleClock), then read its
        sample. True when this tick was late: the wait saw a missed clock, or a clocked read or
        write since the previous wait (counter, valves) reported one, or this read did."""
        self.driver_calls += 1
        try:
            late = self._c.wait_for_next_sample_clock(self._ai._handle, self._timeout_s)
        except DaqmxCError as exc:
            raise self._fail(f"{self._ai_what()}: wait for the sample clock", exc) from exc
        late = self._read_ai() or late or self._late_pending
        self._late_pending = False
        self._ai_fresh = True
        if late:
            self.missed_samples += 1
        return late

    def late_since_wait(self) -> bool:
        """A clocked read or write since the last wait came late (the counter's read, the valves'
        write): the next wait would report it; after the last tick nothing waits, so the loop
        asks here."""
        late, self._late_pending = self._late_pending, False
        if late:
            self.missed_samples += 1
        return late

    def _ai_what(self) -> str:
        return "pressure " + ", ".join(self.map.qualified(self.map.pressure_for(m).channel) for m in (1, 2))

    def _clocked_read(self, what: str, read):
        """read() with late reads retried (each retry is the next clock's sample); returns
        (value, late)."""
        late = False
        for _ in range(MAX_LATE_RETRIES):
            self.driver_calls += 1
            try:
                return read(), late
            except self._nx.errors.Error as exc:
                if not self._is_late(exc):
                    raise self._fail(what, exc) from exc
                late = True
        raise NidaqError(f"nidaq {what}: {MAX_LATE_RETRIES} hardware-timed reads in a row came after their "
                         "sample clock: the loop cannot keep up with the card")

    def _read_ai(self) -> bool:
        _, late = self._clocked_read(self._ai_what(),
                                     lambda: self._ai_reader.read_one_sample(self._ai_buf, timeout=self._timeout_s))
        return late

    # -- the Rig interface -------------------------------------------------------------------------
    def read(self) -> RigReading:
        r = self._reading
        if not self._ai_fresh:
            self._late_pending |= self._read_ai()
        self._ai_fresh = False
        r.ai_volts[0] = self._ai_buf[0]
        r.ai_volts[1] = self._ai_buf[1]
        raw, late = self._clocked_read(f"encoder {self.map.qualified(self.map.encoder.counter)}",
                                       lambda: self._ci_reader.read_one_sample_double(timeout=self._timeout_s))
        self._late_pending |= late
        count = int(round(raw))
        bits = self.map.encoder.counter_bits
        if self.map.encoder.kind == "count_edges" and count >= 1 << (bits - 1):
            count -= 1 << bits  # an up/down register below zero wraps around
        r.encoder_count = count
        if self._di is not None:
            self.driver_calls += 1
            try:
                self._di_reader.read_one_sample_one_line(self._di_buf, timeout=self._timeout_s)
            except self._nx.errors.Error as exc:
                raise self._fail(f"e-stop {self.map.qualified(self.map.estop.line)}", exc) from exc
            level = bool(self._di_buf[0])
            r.estop = (not level) if self.map.estop.active_low else level
        r.timestamp_s = time.perf_counter()
        r.omega_rad_s = math.nan  # a card measures no velocity
        return r

    def write(self, signals: np.ndarray, supply: bool, vent: bool) -> None:
        with self._lock:
            if self._wd_armed:
                self._beat_watchdog(time.monotonic())
            self._out[:] = signals
            enforce_exclusive(self._out)  # the last guard before the valve lines
            self.kernel_calls += 1
            self._write_locked(self._out, (supply, vent))

    def _static_written_or_safe(self) -> tuple[bool, bool]:
        return self._static_written if self._static_written is not None else SAFE_SUPPLY_VENT

    def _level(self, name: str, on: bool) -> bool:
        """The DO line's level for the valve `name` open (on) or closed."""
        return on != self._lines[name].active_low

    def _lines_what(self, names: list[str]) -> str:
        return ", ".join(self.map.qualified(self._lines[n].line) for n in names)

    def _clocked_write(self, what: str, write) -> None:
        """A late hardware-timed write still goes out (at the following clock): a missed sample."""
        self.driver_calls += 1
        try:
            write()
        except self._nx.errors.Error as exc:
            if not self._is_late(exc):
                raise self._fail(what, exc) from exc
            self._late_pending = True

    def _write_locked(self, signals: np.ndarray, supply_vent: tuple[bool, bool], force: bool = False) -> None:
        if self._do is not None:
            buf = self._do_buf
            for i, n in enumerate(self._do_names):
                buf[i] = self._level(n, bool(signals[self._index[n]]))
            self._clocked_write("valves " + self._lines_what(self._do_names),
                                lambda: self._do_writer.write_one_sample_one_line(buf, timeout=self._timeout_s))
        if self._ao is not None:
            buf_ao = self._ao_buf
            for i, n in enumerate(self._ao_names):
                o = self._lines[n]
                buf_ao[i] = o.on_v if signals[self._index[n]] else o.off_v
            self._clocked_write("valves " + self._lines_what(self._ao_names),
                                lambda: self._ao_writer.write_one_sample(buf_ao, timeout=self._timeout_s))
        if self._static is not None and (force or supply_vent != self._static_written):
            values = dict(zip(("supply", "vent"), supply_vent, strict=True))
            for i, n in enumerate(self._static_names):
                self._static_buf[i] = self._level(n, values[n])
            self.driver_calls += 1
            try:
                self._static_writer.write_one_sample_one_line(self._static_buf, timeout=self._timeout_s)
            except self._nx.errors.Error as exc:
                raise self._fail("supply/vent " + self._lines_what(self._static_names), exc) from exc
            self._static_written = tuple(supply_vent)

    def go_safe(self) -> None:
        """Safe pattern now (on demand) or, while the sample clock runs, at its next edge."""
        with self._lock:
            self._out[:] = self._safe
            self._write_locked(self._safe, SAFE_SUPPLY_VENT, force=True)

    def _read_back_safe(self) -> None:
        """The DO lines as the card drives them must be the safe pattern; a device that cannot
        read its output lines back says so with an error, and is taken at its word."""
        expected = self._safe_levels()
        for task, reader, buf, names in self._readback:
            try:
                reader.read_one_sample_one_line(buf, timeout=self._timeout_s)
            except self._nx.errors.DaqError:
                continue
            wrong = [n for i, n in enumerate(names) if bool(buf[i]) != expected[n]]
            if wrong:
                raise NidaqError(f"nidaq closing task {self._name(task)}: valve lines did not read back safe: "
                                 + ", ".join(f"{self.map.qualified(self._lines[n].line)} ({n})" for n in wrong))

    def close(self, quiet: bool = False) -> None:
        """Sample clock stopped, the safe pattern written on demand and read back, then every task
        released, each step even if one fails. The first error is raised after everything is
        released (unless `quiet`: the caller is already reporting the error that made it close)."""
        if self.closed:
            return
        self.closed = True
        first: BaseException | None = None
        if self.opened:
            with self._lock:
                first = self._to_on_demand() if self._clocked else None
            for step in (self.disarm_card_watchdog, self.go_safe, self._read_back_safe):
                try:
                    step()
                except Exception as exc:  # noqa: BLE001 - release the tasks regardless
                    first = first or exc
        for task in reversed(self._tasks):
            for step in (task.stop, task.close):
                try:
                    step()
                except Exception as exc:  # noqa: BLE001 - release the rest regardless
                    first = first or self._fail(f"closing task {self._name(task)}", exc)
        self._tasks.clear()
        if self._claim is not None:
            self._claim.release()
        if first is not None and not quiet:
            raise first
