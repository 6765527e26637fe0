"""The rig's owner: state machine (idle / running / tripped), one real-time thread, the store.

`RigService` runs inside the rig process (server/control/rig_process.py) and,
without a process around it, in `ppam run` / `ppam valve-test`. Commands come from any thread;
everything that touches the rig runs on the one "ppam-rt" thread, as programs on the one
executor (server/control/executor.py, programs in server/control/programs.py):

- idle: the idle monitor ticks every `Rig.idle_period_s` (interlocks stay live: e-stop,
  overpressure, sensors), holding the valves closed (or safe when tripped), and publishes
  telemetry at IDLE_TELEMETRY_HZ;
- a run: the experiment, chunks to the store as it goes;
- a valve or leak test (server/control/valve_test.py), a rig-check step
  (server/control/rig_check.py), a calibration hold: their steps on the same executor, each
  stored as a run of its kind (summary `kind`: valve_test, leak_test, rig_check, calibration;
  `ppam identify --run` replays a valve test) with its `loop` figures.

Messages published through `emit(dict)`: {"kind": "telemetry", ...} (see
programs.telemetry_message) and {"kind": "status", "state", "run_id", "event", ...} on every
state change.
"""

from __future__ import annotations

import math
import os
import platform
import queue
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from hardware.calibration import (
    Calibration,
    fit_channel,
    fits_summary,
    load_calibration,
    nominal_calibration,
    save_calibration,
)
from hardware.channel_map import ChannelMap, load_channel_map
from hardware.interlock import Interlock, InterlockLimits, InterlockTripped, TripRecord, check_pressure_clamp
from hardware.owner_lock import OwnerLock
from hardware.rig import Rig
from hardware.rig_io import RigIO
from ppam_core.config import ConfigError, ExperimentConfig, build_config
from ppam_core.controller import Controller
from ppam_core.params import ResolvedParams, resolve
from ppam_core.signals import SIGNAL_NAMES
from ppam_core.simulate import recorded_summary
from server.control.errors import ProcedureRefused, ProcedureTripped, Refused, reset_first
from server.control.executor import Executor, ProgramOutcome
from server.control.latch import NOT_STORED, clear_latch, load_latch, reserve_latch, save_latch
from server.control.plans import LeakTestPlan, ValveTestPlan
from server.control.programs import (
    ExperimentProgram,
    IdleProgram,
    ProcedureContext,
    ProcedureProgram,
    Steps,
    run_procedure,
)
from server.control.rest import Rest, rest_steps
from server.control.rig_check import check_channels, check_swing, check_valve
from server.control.rig_check_plan import SWING_DEG, SWING_RECORD_S
from server.control.rig_check_plan import summary as rig_check_summary
from server.control.rt_loop import WALL_CLOCK, Heartbeat, LoopClock, Watchdog, check_period, chunk_ticks
from server.control.valve_test import run_leak_test, run_valve_test
from server.datadir import claim_data_dir
from server.runs.channels import idle_telemetry
from server.runs.series_store import RESUMABLE
from server.runs.stop_document import StopDocument, stop_of
from server.runs.storage import TERMINAL_STATUSES, StorageError, StoreWriter, estimated_run_bytes
from server.series.plan import SeriesPlan, plan_from_body
from server.series.progress import next_run, objective_of, tracking_of
from server.series.result import optimum_document

# The rig at rest read by a procedure (the rig check's channels and swing, calibration points)
READ_PERIOD_S = 0.02
# Between runs the telemetry goes out at 10 Hz (and at once when the state or the trip flag
# changes): what a resting rig shows changes slowly, and each message costs both processes.
IDLE_TELEMETRY_HZ = 10.0


def versions() -> dict:
    import numba
    import numpy

    v = {"python": platform.python_version(), "numpy": numpy.__version__, "numba": numba.__version__}
    try:
        from importlib.metadata import version

        v["ppam"] = version("ppam")
    except Exception:  # noqa: BLE001 - not installed: run from a checkout
        v["ppam"] = "unknown"
    try:
        v["git"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                                  text=True, timeout=2).stdout.strip() or "unknown"
    except Exception:  # noqa: BLE001
        v["git"] = "unknown"
    return v


@dataclass(kw_only=True)
class Job:
    """What the loop's thread runs next; `kind` names it in the status messages ("<kind>_ended")."""

    kind: ClassVar[str] = "job"
    future: Future = field(default_factory=Future, init=False)


@dataclass(kw_only=True)
class RunJob(Job):
    kind: ClassVar[str] = "run"
    cfg: ExperimentConfig
    rp: ResolvedParams
    run_id: int


@dataclass(kw_only=True)
class SeriesJob(Job):
    kind: ClassVar[str] = "series"
    series_id: int
    plan: SeriesPlan


@dataclass(kw_only=True)
class ValveTestJob(Job):
    kind: ClassVar[str] = "valve_test"
    plan: ValveTestPlan
    config: ExperimentConfig | None = None


@dataclass(kw_only=True)
class LeakTestJob(Job):
    kind: ClassVar[str] = "leak_test"
    plan: LeakTestPlan
    config: ExperimentConfig | None = None


@dataclass(kw_only=True)
class RigCheckJob(Job):
    kind: ClassVar[str] = "rig_check"
    step: str
    signal: str | None
    swing_deg: float
    record_s: float
    config: ExperimentConfig | None = None


@dataclass(kw_only=True)
class CalibrationHoldJob(Job):
    kind: ClassVar[str] = "calibration"
    samples: int
    reference_bar_abs: float | None = None


def overrun_trip(rig: Rig, cfg: ExperimentConfig) -> int | None:
    """The interlock's overrun policy for this rig: loop.overrun_trip misses in the window trip
    a loop driving a real plant; on a simulated one (None) missed deadlines are only counted."""
    return cfg.loop.overrun_trip if rig.plant_follows_wall_clock else None


def rig_interlock(rig: Rig, cfg: ExperimentConfig) -> Interlock:
    """The interlock the service gives this rig: its encoder's resolution and `overrun_trip`'s policy."""
    return Interlock(InterlockLimits(encoder_counts_per_rev=rig.counts_per_rev, overrun_trip=overrun_trip(rig, cfg)))


class RigService:
    """`claim`: True takes the data directory's owner lock for the service's life
    (server/datadir.py); an OwnerLock already taken (by the CLI, before it loads the rig) is
    adopted and released at shutdown; False only where the parent process holds it (the
    rig process of `ppam serve`)."""

    def __init__(self, rig: Rig, data_dir: Path | str, emit: Callable[[dict], None] | None = None,
                 channel_map: ChannelMap | None = None, claim: bool | OwnerLock = True, clock: LoopClock | None = None):
        self.rig = rig
        self.backend = rig.backend
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._owner = claim if isinstance(claim, OwnerLock) else claim_data_dir(self.data_dir) if claim else None
        self._clock = clock or WALL_CLOCK  # the executor's, the heartbeat's and the watchdog's time (tests: their own)
        try:
            self._open(emit, channel_map)
        except BaseException:
            if self._owner is not None:
                self._owner.release()
            raise

    def _open(self, emit: Callable[[dict], None] | None, channel_map: ChannelMap | None) -> None:
        reserve_latch(self.data_dir)  # first: a trip must be storable even once the disk is full
        self.emit = emit or (lambda msg: None)
        self.channel_map = channel_map or load_channel_map()
        self.interlock = rig_interlock(self.rig, ExperimentConfig())
        self.calibration: Calibration = load_calibration(self.data_dir, nominal_calibration(self.channel_map))
        self.io = RigIO(self.rig, self.interlock, self.calibration)
        self.writer = StoreWriter(self.data_dir / "runs.sqlite", on_failure=self._storage_failed)
        self.versions = versions()
        truth = getattr(self.rig, "truth", None)
        if truth is not None:  # the simulated rig's hidden plant: runs record which one, never its values
            self.versions["sim_truth_sha256"] = truth.sha256
        self.heartbeat = Heartbeat(self._clock)
        self.executor = Executor(self.io, self.heartbeat)  # the only caller of the rig's read and write
        self.watchdog = Watchdog(self.heartbeat, self.interlock, self.rig, on_trip=self._watchdog_tripped)
        self._jobs: queue.Queue[Job] = queue.Queue()
        self._lock = threading.Lock()
        self._activity: str | None = None
        self._run_id: int | None = None
        self._series_id: int | None = None
        self._series_end: str | None = None  # how an operator ended the series: cancelled | stopped
        self._stop_run = threading.Event()
        self._shutdown = threading.Event()
        self._controller: Controller | None = None
        self._config = ExperimentConfig()
        self._last_loop: dict | None = None
        self._last_result: dict | None = None  # the last run's outcome, as returned by its job
        self._last_trip_count = 0
        self._idle_sent: tuple[str, bool] | None = None  # (state, tripped) of the last idle message
        self._idle_ticks = 0
        self._started = time.time()
        self._thread = threading.Thread(target=self._rt_main, name="ppam-rt", daemon=True)
        stale = self.writer.call("abort_unfinished", "rig process restarted (the previous one died)")
        self.stale_runs_aborted = stale
        self.writer.call("stop_unfinished_series", "the rig process restarted (the previous one stopped or died)")
        # the latch outlives the process: start tripped with the stored cause, until reset
        stored = load_latch(self.data_dir)
        if stored is not None:
            self.interlock.trip(stored["reason"], **stored["detail"], restored=True,
                                latched_wall_time_s=stored["wall_time_s"], latched_run_id=stored["run_id"])
        self._latch_io = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ppam-latch")
        self.interlock.on_latch = self._store_latch

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self) -> RigService:
        self.watchdog.start()
        self._thread.start()
        return self

    def shutdown(self, reason: str = "shutdown") -> None:
        """Trip (safe state), end any run as aborted, stop the threads, close the rig and store."""
        if self._shutdown.is_set():
            return
        if self._activity is not None:
            if self._run_id is not None and not self.interlock.tripped:  # else its trip is the run's end event
                self.writer.submit("add_event", self._run_id, self._run_time_s(), "shutdown",
                                   {"reason": reason, "pid": os.getpid()})
            self.interlock.trip(reason)
        self._stop_run.set()
        self._shutdown.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self.watchdog.stop()
        try:
            self.rig.go_safe()
        finally:
            self.rig.close()
            self.writer.close()
            self._latch_io.shutdown(wait=True)
            if self._owner is not None:
                self._owner.release()

    # -- state -------------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        if self.interlock.tripped:
            return "tripped"
        return "running" if self._activity in ("run", "series") else "idle"

    @property
    def activity(self) -> str | None:
        """What drives the rig now (run, series, valve_test, leak_test, rig_check, calibration), None when idle."""
        return self._activity

    def safety_state(self) -> dict:
        """The rig's state in a few fields (the e-stop listener's GET /state and part of health())."""
        rec = self.interlock.trip_record
        return {"state": self.state, "activity": self._activity, "run_id": self._run_id, "series_id": self._series_id,
                "trip": None if rec is None else {"reason": rec.reason, "detail": rec.detail,
                                                  "wall_time_s": rec.wall_time_s}}

    def health(self) -> dict:
        m = self.io.m
        return {
            **self.safety_state(), "backend": self.backend, "pid": os.getpid(),
            "loop": self._last_loop, "calibration": self.calibration.source,
            "storage": self.storage_health(),
            "channel_map": self.channel_map.name if self.backend == "nidaq" else None,
            "uptime_s": time.time() - self._started,
            "last": {"theta_deg": math.degrees(m.theta_rad), "p1_bar_abs": m.p1_abs_bar, "p2_bar_abs": m.p2_abs_bar,
                     "estop_input": bool(m.estop)},
        }

    def storage_health(self) -> dict:
        w = self.writer
        try:
            free = shutil.disk_usage(self.data_dir).free
        except OSError:
            free = None
        return {"state": "ok" if w.failure is None else "error", "error": w.failure,
                "pending_writes": w.pending_writes, "dropped_chunks": w.dropped_chunks, "free_bytes": free}

    def _refuse_if_storage_failed(self) -> None:
        if self.writer.failure is not None:
            raise StorageError(f"the data directory {self.data_dir} cannot be written ({self.writer.failure}); "
                               "free some space: what is kept in memory is written then")

    def _status(self, event: str, **extra: Any) -> None:
        self.emit({"kind": "status", "state": self.state, "activity": self._activity, "run_id": self._run_id,
                   "event": event, **extra})

    def _refuse_if_busy(self) -> None:
        if self.interlock.tripped:
            raise Refused(reset_first(self.interlock.trip_record))
        if self._activity is not None or not self._jobs.empty():
            raise Refused(f"busy ({self._activity or 'queued job'}): stop it first")

    # -- commands ------------------------------------------------------------------------------------
    def start_run(self, config: dict | ExperimentConfig | None = None) -> int:
        """Validate, store as queued, hand to the loop; returns the run id at once."""
        cfg = config if isinstance(config, ExperimentConfig) else build_config(config or {})
        if cfg.sensors.ideal and not self.rig.measures_velocity:
            raise ConfigError(["sensors.ideal = true: this rig measures no velocity; set sensors.ideal = false "
                               "(the controller then differentiates and filters the encoder angle)"])
        check_pressure_clamp(cfg.controller.pressure_max_bar, cfg.model.pneumatics.atm_bar_abs,
                             self.interlock.limits.trip_pressure_bar_abs)
        with self._lock:
            self._refuse_if_storage_failed()
            self._refuse_if_busy()
            self._refuse_if_it_cannot_fit(cfg)
            rp = resolve(cfg)
            run_id = self.writer.call("create_run", cfg.model_dump(mode="json"), self.versions, self.backend, "queued")
            self._begin("run")
            self._run_id = run_id
            job = RunJob(cfg=cfg, rp=rp, run_id=run_id)
            self._jobs.put(job)
        self._status("queued")
        return run_id

    def _refuse_if_it_cannot_fit(self, cfg: ExperimentConfig) -> None:
        ticks = int(round(cfg.run.duration_s / cfg.controller.sample_time_s))
        need = estimated_run_bytes(ticks)
        free = shutil.disk_usage(self.data_dir).free
        if need > free:
            raise StorageError(f"the run would not fit: {ticks} ticks need about {need / 1e6:.1f} MB and "
                               f"{self.data_dir} has {free / 1e6:.1f} MB free (shorten run.duration_s or raise "
                               "controller.sample_time_s, or free some space)")

    def wait_run(self, run_id: int, timeout: float | None = None) -> dict:
        """Block until the run has ended; returns its record (dict)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            rec = self.writer.call("get_run", run_id)
            if rec is not None and rec.status in TERMINAL_STATUSES and self._run_id != run_id:
                return rec.as_dict()
            ended = self._last_result
            if ended is not None and ended["run_id"] == run_id and self._run_id != run_id:
                return {**(rec.as_dict() if rec else {}), **ended}  # ended, its record not yet on disk (full)
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"run {run_id} still {rec.status if rec else 'unknown'} after {timeout} s")
            time.sleep(0.02)

    def stop_run(self) -> bool:
        """End the active run at the next tick (status done, valves closed); False if none. A
        run of a series ends its series `stopped` (resumable)."""
        if self._run_id is None or self._activity not in ("run", "series"):
            return False
        if self._activity == "series":
            self._series_end = self._series_end or "stopped"
        self._stop_run.set()
        return True

    # -- series ----------------------------------------------------------------------------------
    def start_series(self, plan: dict | SeriesPlan) -> int:
        """Validate the whole plan, store it, hand it to the loop; returns the series id at once.
        `plan.config` is the complete configuration of its runs but for the varied keys."""
        p = plan if isinstance(plan, SeriesPlan) else plan_from_body(plan, {})
        with self._lock:
            self._refuse_if_storage_failed()
            self._refuse_if_busy()
            series_id = self.writer.call("create_series", p.model_dump(mode="json"))
            self._queue_series(series_id, p)
        self._status("series_queued", series_id=series_id)
        return series_id

    def resume_series(self, series_id: int) -> int:
        """Continue a stopped series (a trip, Ctrl-C, a restart) with the runs it has not made."""
        with self._lock:
            self._refuse_if_storage_failed()
            self._refuse_if_busy()
            rec = self.writer.call("get_series", series_id)
            if rec is None:
                raise ValueError(f"no series {series_id}")
            if rec.status not in RESUMABLE:
                raise Refused(f"series {series_id} is {rec.status}: only a stopped series resumes")
            p = SeriesPlan.model_validate(rec.plan)
            self.writer.call("set_series", series_id, "running", None)
            self._queue_series(series_id, p)
        self._status("series_queued", series_id=series_id)
        return series_id

    def wait_series(self, series_id: int, timeout_s: float | None = None) -> Any:
        """Block until the series has ended (its job done); its stored record."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while self._series_id == series_id:
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"series {series_id} still running after {timeout_s} s")
            time.sleep(0.05)
        return self.writer.call("get_series", series_id)

    def _queue_series(self, series_id: int, plan: SeriesPlan) -> None:
        self._begin("series")
        self._series_id = series_id
        self._series_end = None
        self._jobs.put(SeriesJob(series_id=series_id, plan=plan))

    def end_series(self, how: str = "stopped") -> bool:
        """End the running series: its current run ends `stopped` (`done`, its data kept) and the
        series `stopped` (resumable: Ctrl-C, SIGTERM) or `cancelled`; False if none runs."""
        if self._activity != "series":
            return False
        self._series_end = how
        self._stop_run.set()
        return True

    def estop(self, source: str = "operator") -> None:
        """Latch the safe state now (from this thread, not waiting for the loop's next tick)."""
        self._go_safe_now("estop", {"source": source})
        self._latch_io.submit(lambda: None).result(5.0)  # the latch is on disk before we answer

    def web_lost(self, stalled_s: float) -> None:
        """The deadman (server/control/deadman.py): the web process stopped proving it is alive
        while something drives the rig. Latched like an e-stop: nobody may be watching."""
        self._go_safe_now("web_lost", {"stalled_s": round(stalled_s, 3)})

    def stop_requested(self) -> None:
        """The web process is shutting down (its SIGTERM): the safe state now, before it drains
        its connections; the run ends aborted (`shutdown`). Not stored as a latch: no fault."""
        if self._activity is not None:
            self._go_safe_now("shutdown", {"source": "the web process is stopping", "pid": os.getpid()})

    def _run_time_s(self) -> float:
        """The running run's time: its ticks so far at its sample time."""
        return self.heartbeat.tick * self._config.controller.sample_time_s

    def _go_safe_now(self, reason: str, detail: dict) -> bool:
        # the run it ends, read before the trip: the loop may end that run before this thread
        # logs the event (seen on a loaded host: a parent_lost e-stop recorded with no run)
        run_id = self._run_id
        latched = self.interlock.trip(reason, **detail)
        if latched:
            self.rig.go_safe()
            self.writer.submit("add_event", run_id, self._run_time_s() if run_id is not None else None, reason, detail)
        self._status(reason)
        return latched

    def reset(self) -> None:
        """Unlatch the interlock (and its stored copy); refused (Refused) while its cause persists
        or while a run or test is active (a reset is not a way to end one)."""
        with self._lock:
            if self._activity is not None:
                what = f"run {self._run_id}" if self._activity == "run" else f"a {self._activity}"
                raise Refused(f"reset refused: {what} is active (stop it first)")
            self._refuse_if_storage_failed()
            try:
                self.interlock.reset()
            except InterlockTripped as exc:
                raise Refused(str(exc)) from None
        self._latch_io.submit(clear_latch, self.data_dir).result(5.0)
        self._last_trip_count = self.interlock.trip_count
        self._log_event("reset", {})
        self._status("reset")

    def set_gains(self, kp: float, kd: float, ki: float) -> dict:
        """Change the PID gains, during a run too; ranges as in controller.kp/kd/ki."""
        c = build_config({"controller": {"kp": kp, "kd": kd, "ki": ki}}).controller
        ctl = self._controller
        t_s = tick = None
        if ctl is not None:
            ctl.set_gains(c.kp, c.kd, c.ki)
            # the first tick to run with them (give or take the one in progress): the run's record
            # of the gains actually used (docs/reliability.md, "gain changes")
            tick = self.heartbeat.tick
            t_s = tick * self._config.controller.sample_time_s  # the same tick: the loop runs on meanwhile
        self._config = self._config.model_copy(update={"controller": self._config.controller.model_copy(
            update={"kp": c.kp, "kd": c.kd, "ki": c.ki})})
        detail = {"kp": c.kp, "kd": c.kd, "ki": c.ki} | ({} if tick is None else {"tick": tick})
        self.writer.submit("add_event", self._run_id, t_s, "set_gains", detail)
        return {"kp": c.kp, "kd": c.kd, "ki": c.ki, "applied_to_run": ctl is not None, "t_s": t_s}

    def audit(self, kind: str, detail: dict, run_id: int | None = None) -> int | None:
        """Store an operator action written by the web process (the only writer is this process):
        into run `run_id`, else the active run, else as a rig-level event. Returns the run id used."""
        rid = self._run_id if run_id is None else int(run_id)
        self.writer.call("add_event", rid, None, str(kind), dict(detail))
        return rid

    def valve_test(self, muscle: int, signal: str, timeout: float = 30.0, config: ExperimentConfig | None = None,
                   **plan: Any) -> dict:
        """`config` (default: the last run's) is the model the expected slope is computed with."""
        return self._submit(ValveTestJob(plan=ValveTestPlan(muscle=muscle, signal=signal, **plan), config=config)
                            ).result(timeout)

    def leak_test(self, timeout: float = 30.0, config: ExperimentConfig | None = None, **plan: Any) -> dict:
        return self._submit(LeakTestJob(plan=LeakTestPlan(**plan), config=config)).result(timeout)

    def rig_check(self, step: str, signal: str | None = None, swing_deg: float = SWING_DEG,
                  record_s: float = SWING_RECORD_S, timeout: float = 60.0,
                  config: ExperimentConfig | None = None) -> list[dict]:
        """One step of the bring-up check (server/control/rig_check.py): "channels", "swing" or
        "valve" (with `signal`, one of SIGNAL_NAMES). Returns its checks. The read-only steps run
        with the interlock tripped too; a valve step then fails, naming the trip."""
        if step not in ("channels", "swing", "valve"):
            raise ConfigError([f"rig check step '{step}': expected channels, swing or valve"])
        if step == "valve" and signal not in SIGNAL_NAMES:
            raise ConfigError([f"rig check valve signal '{signal}': expected one of {', '.join(SIGNAL_NAMES)}"])
        if not 5.0 <= swing_deg <= 35.0:
            raise ConfigError([f"rig check swing_deg = {swing_deg:g}: allowed 5-35 deg (the joint's range)"])
        if not 1.0 <= record_s <= 30.0:
            raise ConfigError([f"rig check record_s = {record_s:g}: allowed 1-30 s"])
        with self._lock:
            if self._activity is not None or not self._jobs.empty():
                raise Refused(f"busy ({self._activity or 'queued job'}): stop it first")
            self._begin("rig_check")
            job = RigCheckJob(step=step, signal=signal, swing_deg=swing_deg, record_s=record_s, config=config)
            self._jobs.put(job)
        return job.future.result(timeout)

    def record_rig_check(self, checks: list[dict]) -> dict:
        """Store the pass/fail table as a rig-level event `rig_check`; returns {"pass", "checks"}."""
        doc = rig_check_summary(list(checks))
        self._log_event("rig_check", {**doc, "backend": self.backend,
                                      "channel_map": self.channel_map.name if self.backend == "nidaq" else None})
        return doc

    def calibration_point(self, p_bar_abs: float, samples: int = 50) -> dict:
        """`ppam calibrate`'s step: mean volts of both channels with both muscles at a known
        absolute pressure, which the simulated rig's reference regulator sets (on the real rig the
        operator has set it on the reference gauge before asking)."""
        if not 1.0 <= p_bar_abs <= 4.0:
            raise Refused(f"calibration pressure {p_bar_abs:g} bar abs outside [1, 4] bar abs")
        return self._submit(CalibrationHoldJob(samples=samples, reference_bar_abs=p_bar_abs)).result(30.0)

    def store_calibration(self, pressures_bar_abs: list[float], volts: list[list[float]]) -> dict:
        """Fit each channel's volts against the known pressures, store calibration.json, use it."""
        fits = [fit_channel(m, pressures_bar_abs, [v[m - 1] for v in volts]) for m in (1, 2)]
        path = save_calibration(self.data_dir, fits, self.backend)
        self.set_calibration(load_calibration(self.data_dir, nominal_calibration(self.channel_map)))
        summary = fits_summary(fits)
        self._log_event("calibration", {"path": str(path), "pressures_bar_abs": list(pressures_bar_abs),
                                        **{k: {"offset_v": v["offset_v"], "sensitivity_v_per_bar": v["sensitivity_v_per_bar"],
                                               "max_abs_residual_bar": v["max_abs_residual_bar"]}
                                           for k, v in summary.items()}})
        return {"path": str(path), "channels": summary}

    def set_calibration(self, calibration: Calibration) -> None:
        self.calibration = calibration
        self.io.set_calibration(calibration)

    def _begin(self, activity: str) -> None:
        """A new activity (under the lock): a stop asked of the one before, e.g. one that came as
        that run ended by itself, must not stop this one."""
        self._activity = activity
        self._stop_run.clear()

    def _submit(self, job: Job) -> Future:
        with self._lock:
            self._refuse_if_storage_failed()
            self._refuse_if_busy()
            self._begin(job.kind)
            self._jobs.put(job)
        return job.future

    # -- the real-time thread ------------------------------------------------------------------------
    def _rt_main(self) -> None:
        """The executor's thread: the idle monitor between jobs, each job's programs in turn."""
        while not self._shutdown.is_set():
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                self._idle()
                continue
            result: Any = None
            error: BaseException | None = None
            try:
                result = self._execute(job)
            except BaseException as exc:  # noqa: BLE001 - reported to the caller, rig made safe
                error = exc
                if not isinstance(exc, ProcedureRefused | Refused | ProcedureTripped | ValueError):
                    self.interlock.trip("job_error", error=f"{type(exc).__name__}: {exc}")
                    self.rig.go_safe()
                if isinstance(job, RunJob):
                    run_id = job.run_id
                    self.writer.submit("add_event", run_id, None, "error", {"error": f"{type(exc).__name__}: {exc}"})
                    self.writer.submit("end_run", run_id, StopDocument("failed", "failed", 0, 0).as_dict())
            finally:
                with self._lock:
                    self._activity = None
                    self._controller = None
                    self._run_id = None
                    self._series_id = None
                self._status(f"{job.kind}_ended")
                # Answered only now: a caller that starts its next step at once (the rig check's
                # steps, a script's valve tests) must find this activity ended, not "busy".
                if error is None:
                    job.future.set_result(result)
                else:
                    job.future.set_exception(error)
        # leaving: whatever happens, the rig ends safe
        self.rig.go_safe()

    def _idle(self) -> None:
        """One segment of the idle monitor on the executor, until a job is queued (or shutdown)."""
        program = IdleProgram(self.io, resolve(self._config), self.rig.idle_period_s,
                              until=lambda: not self._jobs.empty() or self._shutdown.is_set(),
                              message=self._idle_message, on_tick=self._idle_seen)
        outcome = self.executor.run(program, on_telemetry=self.emit)
        if outcome.end == "failed":  # the executor tripped it (its cause: loop_error, card_watchdog) and made it safe
            self._idle_seen(None)  # that trip, logged once
            self._shutdown.wait(self.rig.idle_period_s)

    def _idle_seen(self, m: Any) -> None:
        """Each idle tick: a trip that happened at rest (e-stop input, a sensor) is logged once."""
        if self.interlock.trip_count != self._last_trip_count:
            self._last_trip_count = self.interlock.trip_count
            rec = self.interlock.trip_record
            if rec is not None:
                self._log_event("trip", {"reason": rec.reason, **rec.detail})
                self._status("trip", reason=rec.reason)

    def _idle_message(self, m: Any) -> dict | None:
        """Idle telemetry at IDLE_TELEMETRY_HZ, and at once when the state or the trip flag changes."""
        self._idle_ticks += 1
        shown = (self.state, bool(m.tripped))
        every = max(1, round(1.0 / (IDLE_TELEMETRY_HZ * self.rig.idle_period_s)))
        if shown == self._idle_sent and self._idle_ticks % every:
            return None
        self._idle_sent = shown
        atm_bar = self._atm_bar()
        return idle_telemetry(m.t_s, m.theta_rad, m.p1_abs_bar - atm_bar, m.p2_abs_bar - atm_bar,
                              [int(x) for x in self.io.out], bool(m.tripped), self.state)

    def _atm_bar(self) -> float:
        return self._config.model.pneumatics.atm_bar_abs

    def _execute(self, job: Job) -> Any:
        match job:
            case RunJob():
                return self._execute_run(job.cfg, job.rp, job.run_id)
            case SeriesJob():
                return self._execute_series(job.series_id, job.plan)
            case ValveTestJob() | LeakTestJob():
                return self._execute_test(job)
            case RigCheckJob():
                cfg = job.config or self._config
                return self._execute_rig_check(cfg, resolve(cfg), job.step, job.signal, job.swing_deg, job.record_s)
            case CalibrationHoldJob():
                cfg = self._config
                return self._calibration_hold(cfg, resolve(cfg), job.samples, job.reference_bar_abs)
        raise TypeError(f"no such job: {type(job).__name__}")

    def _execute_test(self, job: ValveTestJob | LeakTestJob) -> dict:
        cfg = job.config or self._config
        rp = resolve(cfg)
        run = run_valve_test if isinstance(job, ValveTestJob) else run_leak_test
        try:
            result = run(self.executor, rp, job.plan, cfg.controller.sample_time_s, self._stop_run)
        except ProcedureTripped as exc:
            outcome = getattr(exc, "outcome", None)
            if outcome is not None and outcome.ticks:
                self._store_program_run(cfg, outcome, job.kind, {**job.plan.model_dump(), "error": str(exc)}, "aborted")
            raise
        outcome = result.pop("outcome")
        doc = {k: v for k, v in result.items() if k not in ("samples",)}
        result["run_id"] = self._store_program_run(cfg, outcome, job.kind, doc)
        self._log_event(job.kind, {**{k: v for k, v in doc.items() if k != "loop"}, "run_id": result["run_id"]})
        return result

    def _calibration_hold(self, cfg: ExperimentConfig, rp: ResolvedParams, samples: int,
                          reference_bar_abs: float | None) -> dict:
        """Mean volts of both pressure channels over `samples` ticks with the valves closed."""
        volts: list = []
        # the simulated reference regulator holds both muscles at the known pressure throughout
        hold = self.rig.hold_reference_pressures if reference_bar_abs is not None and self.rig.has_reference_regulator \
            else None

        def steps(ctx: ProcedureContext) -> Steps:
            for i in range(samples + 1):
                if hold is not None:
                    hold(reference_bar_abs, reference_bar_abs)
                m = yield ctx.io.closed_signals
                if i:  # the first tick was read before the reference was held
                    volts.append(m.volts[:2].copy())

        program = ProcedureProgram("calibration", steps, rp, READ_PERIOD_S, (samples + 1) * READ_PERIOD_S + 1.0, self.io,
                                   ends_on_trip=False)
        _, outcome = run_procedure(self.executor, program, self._stop_run)
        mean = np.mean(np.array(volts), axis=0)
        self._store_program_run(cfg, outcome, "calibration", {"reference_bar_abs": reference_bar_abs,
                                                               "volts": mean.tolist()})
        return {"volts": mean.tolist(), "loop": outcome.loop}

    def _store_program_run(self, cfg: ExperimentConfig, outcome: ProgramOutcome, kind: str, result: dict,
                           status: str = "done") -> int | None:
        """A procedure's every tick as a run (summary `kind` names it, `result` is its verdict,
        `loop` its timing; `aborted` with the error when the interlock tripped during it), so
        that `ppam identify --run ID` replays it like any run. Written before the procedure
        answers, so the caller can read it at once. None when the disk refuses it (the verdict
        stands; the writer's failure state reports the disk)."""
        w = self.writer
        try:
            run_id = w.call("create_run", cfg.model_dump(mode="json"), self.versions, self.backend, "running")
        except StorageError:
            return None
        rows, extra = outcome.records, outcome.extra
        per_chunk = chunk_ticks(outcome.timing.period_s)
        for chunk, tick0 in enumerate(range(0, rows.shape[0], per_chunk)):
            w.submit("append_chunk", run_id, chunk, tick0, rows[tick0:tick0 + per_chunk], extra[tick0:tick0 + per_chunk])
        trip = self.interlock.trip_record
        if status != "done" and trip is not None:  # what ended it, on its own time axis
            w.submit("add_event", run_id, rows.shape[0] * outcome.timing.period_s, "trip", {"reason": trip.reason,
                                                                                             **trip.detail})
        stop = stop_of("completed" if status == "done" else "tripped", trip, rows.shape[0], rows.shape[0])
        summary = {"kind": kind, kind: {k: v for k, v in result.items() if k != "loop"}, "energy": None,
                   "tracking": None, "ps": None}
        w.call("end_run", run_id, stop.as_dict(), summary, outcome.loop)
        return run_id

    def _execute_rig_check(self, cfg: ExperimentConfig, rp: ResolvedParams, step: str, signal: str | None,
                           swing_deg: float, record_s: float) -> list[dict]:
        if step == "channels":
            # a simulated rig starts hanging at rest (a real one: the operator lets it settle)
            self.rig.prepare_run(build_config(cfg.model_dump(mode="json"),
                                              [{"trajectory": {"initial_angle_deg": 0.0, "approach_s": 1.0}}]))
            self.interlock.rebase_encoder()
            checks, outcome = check_channels(self.executor, rp, self.channel_map, cfg.model.pneumatics.atm_bar_abs,
                                             READ_PERIOD_S, on_card=self.backend != "sim")
        elif step == "swing":
            checks, outcome = check_swing(self.executor, rp, swing_deg, READ_PERIOD_S, record_s)
        else:
            result, outcome = check_valve(self.executor, rp, signal, cfg.controller.sample_time_s, self._stop_run)
            checks = [result]
        if outcome is not None:
            status = "done" if outcome.end == "completed" else "aborted"
            self._store_program_run(cfg, outcome, "rig_check", {"step": step, "signal": signal, "checks": checks},
                                    status)
        return checks

    def _execute_series(self, series_id: int, plan: SeriesPlan) -> dict:
        """The series' runs in turn on the loop, each after a rest; the plan's next run is read
        from the runs stored so far, so a resumed series makes only those it has not made."""
        try:
            return self._series_runs(series_id, plan)
        except BaseException as exc:  # the rig is made safe by the caller; the series says why it ended
            status = "stopped" if isinstance(exc, StorageError) else "failed"
            self._end_series(series_id, plan, status, {"reason": type(exc).__name__, "detail": str(exc)})
            raise

    def _series_runs(self, series_id: int, plan: SeriesPlan) -> dict:
        w = self.writer
        self._status("series_started", series_id=series_id)
        while True:
            runs = w.call("series_runs", series_id)
            nxt = next_run(plan, runs)
            if nxt is None:
                return self._end_series(series_id, plan, "done", None)
            if self._stop_run.is_set() or self.interlock.tripped:
                return self._end_series(series_id, plan, self._series_end or "stopped",
                                        self._series_cause("before its next run"))
            cfg = plan.run_config({}, nxt.values)
            rp = resolve(cfg)
            rest = self._rest(plan, rp)
            if rest is None:
                return self._end_series(series_id, plan, self._series_end or "stopped", self._series_cause("at rest"))
            try:
                self._refuse_if_it_cannot_fit(cfg)
            except StorageError as exc:  # resumable once there is room
                return self._end_series(series_id, plan, "stopped", {"reason": "storage", "detail": str(exc)})
            run_id = w.call("create_run", cfg.model_dump(mode="json"), self.versions, self.backend, "queued")
            with self._lock:
                self._run_id = run_id
            tag = {"id": series_id, "index": nxt.index, "rest": rest.as_dict()}
            result = self._execute_run(cfg, rp, run_id, series=tag)
            summary = result["summary"]
            counted = result["stop"]["exit_status"] == "completed"
            w.call("add_series_run", series_id, {
                "run_id": run_id, "index": nxt.index, "point": nxt.point, "values": nxt.values,
                "objective": objective_of(summary, plan.objective), "tracking_rms_deg": tracking_of(summary),
                "counted": counted})
            self._status("series_progress", series_id=series_id, run_id=run_id, index=nxt.index)
            if not counted:
                return self._end_series(series_id, plan, self._series_end or "stopped",
                                        self._series_cause(f"in run {run_id}", result["stop"]["reason"]))

    def _series_cause(self, where: str, ended_by: str | None = None) -> dict:
        trip = self.interlock.trip_record
        if trip is not None:
            return {"reason": trip.reason, "detail": f"the rig tripped {where}", "trip": trip.detail}
        if self._series_end is not None:
            return {"reason": self._series_end, "detail": f"ended by the operator {where}"}
        return {"reason": ended_by or "stopped", "detail": f"the run ended {ended_by or 'early'} {where}"}

    def _end_series(self, series_id: int, plan: SeriesPlan, status: str, cause: dict | None) -> dict:
        runs = self.writer.call("series_runs", series_id)
        optimum = optimum_document(plan, runs)
        self.writer.call("set_series", series_id, status, cause, optimum)
        self._status("series_ended", series_id=series_id, series_status=status)
        return {"series_id": series_id, "status": status, "cause": cause, "optimum": optimum,
                "n_runs": sum(1 for r in runs if r.counted)}

    def _rest(self, plan: SeriesPlan, rp: ResolvedParams) -> Rest | None:
        """Vent and wait until still, at most plan.rest_s; None when a trip or a stop ended it."""
        if plan.rest_s <= 0.0:
            return Rest(0.0, 0.0, False)
        program = ProcedureProgram("rest", rest_steps(plan.rest_s, plan.settle_deg, READ_PERIOD_S), rp,
                                   READ_PERIOD_S, plan.rest_s + 1.0, self.io, telemetry_every=1)
        try:
            rest, _ = run_procedure(self.executor, program, self._stop_run)
        except (ProcedureTripped, ProcedureRefused):
            return None
        return rest

    def _execute_run(self, cfg: ExperimentConfig, rp: ResolvedParams, run_id: int, series: dict | None = None) -> dict:
        """`series`: the run is one of a series ({"id", "index"}); the series keeps the rig."""
        w = self.writer
        self._config = cfg
        self.rig.prepare_run(cfg)
        self.interlock.rebase_encoder()
        self.interlock.limits = replace(self.interlock.limits, encoder_counts_per_rev=self.rig.counts_per_rev,
                                        overrun_trip=overrun_trip(self.rig, cfg))
        controller = Controller(rp.controller)
        self._controller = controller
        n_ticks = int(round(cfg.run.duration_s / cfg.controller.sample_time_s))
        w.call("set_status", run_id, "running")
        w.submit("add_event", run_id, 0.0, "start", {"ticks": n_ticks, "period_s": cfg.controller.sample_time_s})
        self._status("started")
        trips_before = self.interlock.trip_count

        def on_chunk(chunk: int, tick0: int, rows: np.ndarray, extra: np.ndarray) -> None:
            w.submit("append_chunk", run_id, chunk, tick0, rows, extra)

        check_period(cfg.controller.sample_time_s)
        outcome = self.executor.run(ExperimentProgram(controller, rp, n_ticks, run_id), stop=self._stop_run,
                                    on_chunk=on_chunk, on_telemetry=self.emit)
        with self._lock:  # the loop has ended: the rig is free before its record is written, so
            if series is None:  # whoever sees the run ended in the database may reset at once
                self._activity = None
            self._controller = None
            self._run_id = None
        loop = outcome.timing.summary()
        self._last_loop = loop
        t_end = outcome.ticks * cfg.controller.sample_time_s
        if self.interlock.trip_count != trips_before:
            rec = self.interlock.trip_record
            self._last_trip_count = self.interlock.trip_count
            if rec is not None:
                w.submit("add_event", run_id, t_end, "trip", {"reason": rec.reason, **rec.detail})
        samples = w.call("sample_count", run_id)  # after every chunk: the writer runs in order
        stop = stop_of(outcome.end, self.interlock.trip_record if outcome.end == "tripped" else None, outcome.ticks,
                       samples)
        # ended before the energy accounting window: no energy figures
        figures = recorded_summary(cfg, outcome.records, outcome.accumulators) or {"energy": None, "tracking": None,
                                                                                   "ps": None}
        summary = dict(figures)
        if series is not None:
            summary["series"] = series
        if outcome.end == "stopped":
            w.submit("add_event", run_id, t_end, "operator_stop", {})
        if outcome.error:
            w.submit("add_event", run_id, t_end, "error", {"error": outcome.error})
        w.call("end_run", run_id, stop.as_dict(), summary, loop)
        self._last_result = {"run_id": run_id, "status": stop.status, "stop": stop.as_dict(), "summary": summary,
                             "loop": loop}
        return self._last_result

    def _storage_failed(self, error: str) -> None:
        """StoreWriter.on_failure (on the writer thread): the run cannot be recorded, so it ends
        now, in the safe state; its status (`failed`) and events wait in memory for space."""
        if self.interlock.trip("storage_error", error=error, data_dir=str(self.data_dir)):
            self.rig.go_safe()
        self._status("trip", reason="storage_error")

    def _store_latch(self, rec: TripRecord) -> None:
        """Interlock.on_latch: on the latch thread, so the tripping thread (the loop) never waits."""
        if rec.reason not in NOT_STORED:
            self._latch_io.submit(self._save_latch, rec, self._run_id)

    def _save_latch(self, rec: TripRecord, run_id: int | None) -> None:
        try:
            save_latch(self.data_dir, rec, run_id)
        except OSError as exc:  # e.g. a full disk: the latch still holds in memory
            print(f"ppam: the latch ({rec.reason}) could not be stored: {exc}", file=sys.stderr, flush=True)

    def _watchdog_tripped(self, stalled_s: float) -> None:
        self._status("trip", reason="watchdog", stalled_s=stalled_s)

    def _log_event(self, kind: str, detail: dict, run_id: int | None = None) -> None:
        """An event of `run_id` when given, else of the run going now (of none while idle)."""
        self.writer.submit("add_event", self._run_id if run_id is None else run_id, None, kind, detail)
