"""The rig's owner: state machine (idle / running / tripped), one real-time thread, the store.

`RigService` runs inside the controller process (server/control/rig_process.py) and,
without a process around it, in `ppam run` / `ppam valve-test`. Commands come from any thread;
everything that touches the rig runs on the one "ppam-rt" thread:

- idle: a monitor ticks every IDLE_PERIOD_S (interlocks stay live: e-stop, overpressure,
  sensors), holding the valves closed (or safe when tripped), and publishes telemetry;
- a run: the deadline-scheduled loop of rt_loop.run_experiment, chunks to the store;
- a valve or leak test: server/control/valve_test.py on the same guarded rig.

Messages published through `emit(dict)`: {"kind": "telemetry", ...} (see rt_loop.telemetry_message)
and {"kind": "status", "state", "run_id", "event", ...} on every state change.
"""

from __future__ import annotations

import math
import os
import platform
import queue
import subprocess
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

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
from hardware.interlock import Interlock, InterlockLimits, InterlockTripped, clamped_controller_params
from hardware.rig import Rig
from hardware.rig_io import RigIO
from ppam_core.config import ConfigError, ExperimentConfig, build_config
from ppam_core.controller import Controller
from ppam_core.params import ResolvedParams, resolve
from ppam_core.simulate import evaluate
from server.control.rt_loop import Heartbeat, LoopOutcome, Watchdog, run_experiment
from server.control.valve_test import (
    LeakTestPlan,
    ProcedureRefused,
    ProcedureTripped,
    ValveTestPlan,
    run_leak_test,
    run_valve_test,
)
from server.runs.storage import StoreWriter

IDLE_PERIOD_S = 0.02
STATES = ("idle", "running", "tripped")


class Refused(RuntimeError):
    """The command is not allowed in the current state (HTTP 409)."""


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


@dataclass
class _Job:
    kind: str  # run | valve_test | leak_test | calibrate_read
    args: dict
    future: Future = field(default_factory=Future)


def data_dir_default() -> Path:
    return Path(os.environ.get("PPAM_DATA", "./data"))


class RigService:
    def __init__(self, rig: Rig, data_dir: Path | str, emit: Callable[[dict], None] | None = None,
                 channel_map: ChannelMap | None = None, idle_period_s: float = IDLE_PERIOD_S):
        self.rig = rig
        self.backend = rig.backend
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.emit = emit or (lambda msg: None)
        self.channel_map = channel_map or load_channel_map()
        self.interlock = Interlock(InterlockLimits(encoder_counts_per_rev=rig.counts_per_rev))
        self.calibration: Calibration = load_calibration(self.data_dir, nominal_calibration(self.channel_map))
        self.io = RigIO(rig, self.interlock, self.calibration)
        self.writer = StoreWriter(self.data_dir / "runs.sqlite")
        self.versions = versions()
        self.idle_period_s = idle_period_s
        self.heartbeat = Heartbeat()
        self.watchdog = Watchdog(self.heartbeat, self.interlock, rig, on_trip=self._watchdog_tripped)
        self._jobs: queue.Queue[_Job] = queue.Queue()
        self._lock = threading.Lock()
        self._activity: str | None = None
        self._run_id: int | None = None
        self._stop_run = threading.Event()
        self._shutdown = threading.Event()
        self._controller: Controller | None = None
        self._config = ExperimentConfig()
        self._last_loop: dict | None = None
        self._last_trip_count = 0
        self._started = time.time()
        self._thread = threading.Thread(target=self._rt_main, name="ppam-rt", daemon=True)
        stale = self.writer.call("abort_unfinished", "controller process restarted (the previous one died)")
        self.stale_runs_aborted = stale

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

    # -- state -------------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        if self.interlock.tripped:
            return "tripped"
        return "running" if self._activity == "run" else "idle"

    def health(self) -> dict:
        rec = self.interlock.trip_record
        m = self.io.m
        return {
            "state": self.state, "activity": self._activity, "backend": self.backend, "pid": os.getpid(),
            "run_id": self._run_id,
            "trip": None if rec is None else {"reason": rec.reason, "detail": rec.detail, "wall_time_s": rec.wall_time_s},
            "loop": self._last_loop, "calibration": self.calibration.source,
            "channel_map": self.channel_map.name if self.backend == "nidaq" else None,
            "uptime_s": time.time() - self._started,
            "last": {"theta_deg": math.degrees(m.theta_rad), "p1_bar_abs": m.p1_abs_bar, "p2_bar_abs": m.p2_abs_bar,
                     "estop_input": bool(m.estop)},
        }

    def _status(self, event: str, **extra: Any) -> None:
        self.emit({"kind": "status", "state": self.state, "activity": self._activity, "run_id": self._run_id,
                   "event": event, **extra})

    def _refuse_if_busy(self) -> None:
        if self.interlock.tripped:
            rec = self.interlock.trip_record
            raise Refused(f"interlock tripped ({rec.reason if rec else '?'}): reset first")
        if self._activity is not None or not self._jobs.empty():
            raise Refused(f"busy ({self._activity or 'queued job'}): stop it first")

    # -- commands ------------------------------------------------------------------------------------
    def start_run(self, config: dict | ExperimentConfig | None = None) -> int:
        """Validate, store as queued, hand to the loop; returns the run id at once."""
        cfg = config if isinstance(config, ExperimentConfig) else build_config(config or {})
        if cfg.sensors.ideal and not self.rig.measures_velocity:
            raise ConfigError(["sensors.ideal = true: this rig measures no velocity; set sensors.ideal = false "
                               "(the controller then differentiates and filters the encoder angle)"])
        with self._lock:
            self._refuse_if_busy()
            rp = resolve(cfg)
            run_id = self.writer.call("create_run", cfg.model_dump(mode="json"), self.versions, self.backend, "queued")
            self._activity = "run"
            self._run_id = run_id
            self._stop_run.clear()
            job = _Job("run", {"cfg": cfg, "rp": rp, "run_id": run_id})
            self._jobs.put(job)
        self._status("queued")
        return run_id

    def wait_run(self, run_id: int, timeout: float | None = None) -> dict:
        """Block until the run has ended; returns its record (dict)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            rec = self.writer.call("get_run", run_id)
            if rec is not None and rec.status in ("done", "aborted", "failed") and self._run_id != run_id:
                return rec.as_dict()
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"run {run_id} still {rec.status if rec else 'unknown'} after {timeout} s")
            time.sleep(0.02)

    def stop_run(self) -> bool:
        """End the active run at the next tick (status done, valves closed); False if none."""
        if self._activity != "run":
            return False
        self._stop_run.set()
        return True

    def estop(self, source: str = "operator") -> None:
        """Latch the safe state now (from this thread, not waiting for the loop's next tick)."""
        if self.interlock.trip("estop", source=source):
            self.rig.go_safe()
            self._log_event("estop", {"source": source})
        self._status("estop")

    def reset(self) -> None:
        """Unlatch the interlock; refused (Refused) while its cause persists."""
        try:
            self.interlock.reset()
        except InterlockTripped as exc:
            raise Refused(str(exc)) from None
        self._last_trip_count = self.interlock.trip_count
        self._log_event("reset", {})
        self._status("reset")

    def set_gains(self, kp: float, kd: float, ki: float) -> dict:
        """Change the PID gains, during a run too; ranges as in controller.kp/kd/ki."""
        c = build_config({"controller": {"kp": kp, "kd": kd, "ki": ki}}).controller
        ctl = self._controller
        if ctl is not None:
            ctl.set_gains(c.kp, c.kd, c.ki)
        self._config = self._config.model_copy(update={"controller": self._config.controller.model_copy(
            update={"kp": c.kp, "kd": c.kd, "ki": c.ki})})
        self._log_event("set_gains", {"kp": c.kp, "kd": c.kd, "ki": c.ki})
        return {"kp": c.kp, "kd": c.kd, "ki": c.ki, "applied_to_run": ctl is not None}

    def audit(self, kind: str, detail: dict, run_id: int | None = None) -> int | None:
        """Store an operator action written by the web process (the only writer is this process):
        into run `run_id`, else the active run, else as a rig-level event. Returns the run id used."""
        rid = self._run_id if run_id is None else int(run_id)
        self.writer.call("add_event", rid, None, str(kind), dict(detail))
        return rid

    def valve_test(self, muscle: int, signal: str, timeout: float = 30.0, **plan: Any) -> dict:
        return self._test("valve_test", ValveTestPlan(muscle=muscle, signal=signal, **plan), timeout)

    def leak_test(self, timeout: float = 30.0, **plan: Any) -> dict:
        return self._test("leak_test", LeakTestPlan(**plan), timeout)

    def read_channels(self, samples: int = 50) -> dict:
        """Mean volts of both pressure channels over `samples` idle ticks (for calibration)."""
        return self._submit("read_channels", {"samples": samples}, "calibration").result(30.0)

    def calibration_point(self, p_bar_abs: float, samples: int = 50) -> dict:
        """`ppam calibrate`'s step: mean volts of both channels with both muscles at a known
        absolute pressure, which the simulated rig's reference regulator sets (on the real rig the
        operator has set it on the reference gauge before asking)."""
        if not 1.0 <= p_bar_abs <= 4.0:
            raise Refused(f"calibration pressure {p_bar_abs:g} bar abs outside [1, 4] bar abs")
        return self._submit("read_channels", {"samples": samples, "reference_bar_abs": p_bar_abs},
                            "calibration").result(30.0)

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

    def _test(self, kind: str, plan: Any, timeout: float) -> dict:
        return self._submit(kind, {"plan": plan}, kind).result(timeout)

    def _submit(self, kind: str, args: dict, activity: str) -> Future:
        with self._lock:
            self._refuse_if_busy()
            self._activity = activity
            job = _Job(kind, args)
            self._jobs.put(job)
        return job.future

    # -- the real-time thread ------------------------------------------------------------------------
    def _rt_main(self) -> None:
        next_idle = time.monotonic()
        while not self._shutdown.is_set():
            try:
                job = self._jobs.get(timeout=max(0.0, next_idle - time.monotonic()))
            except queue.Empty:
                self._idle_tick()
                next_idle = max(next_idle + self.idle_period_s, time.monotonic())
                continue
            try:
                result = self._execute(job)
                job.future.set_result(result)
            except BaseException as exc:  # noqa: BLE001 - reported to the caller, rig made safe
                if not isinstance(exc, ProcedureRefused | Refused | ProcedureTripped | ValueError):
                    self.interlock.trip("job_error", error=f"{type(exc).__name__}: {exc}")
                    self.rig.go_safe()
                if job.kind == "run":
                    run_id = job.args["run_id"]
                    self.writer.submit("add_event", run_id, None, "error", {"error": f"{type(exc).__name__}: {exc}"})
                    self.writer.submit("set_status", run_id, "failed")
                job.future.set_exception(exc)
            finally:
                with self._lock:
                    self._activity = None
                    self._controller = None
                    if job.kind == "run":
                        self._run_id = None
                self._status(f"{job.kind}_ended")
            next_idle = time.monotonic()
        # leaving: whatever happens, the rig ends safe
        self.rig.go_safe()

    def _idle_tick(self) -> None:
        try:
            self.rig.configure_period(self.idle_period_s)
            self.interlock.set_tick_period(self.idle_period_s)
            m = self.io.measure()
            self.io.apply(self.io.safe_signals if m.tripped else self.io.closed_signals)
        except Exception as exc:  # noqa: BLE001 - a failing rig trips and stays safe
            if self.interlock.trip("rig_error", error=f"{type(exc).__name__}: {exc}"):
                self._log_event("trip", {"reason": "rig_error", "error": str(exc)})
            self.rig.go_safe()
            return
        if self.interlock.trip_count != self._last_trip_count:
            self._last_trip_count = self.interlock.trip_count
            rec = self.interlock.trip_record
            if rec is not None:
                self._log_event("trip", {"reason": rec.reason, **rec.detail})
                self._status("trip", reason=rec.reason)
        self.emit({"kind": "telemetry", "run_id": None, "tick": None, "t_s": m.t_s,
                   "theta_deg": math.degrees(m.theta_rad), "p1_bar": m.p1_abs_bar - self._atm_bar(),
                   "p2_bar": m.p2_abs_bar - self._atm_bar(), "signals": [int(x) for x in self.io.out],
                   "tripped": bool(m.tripped), "state": self.state})

    def _atm_bar(self) -> float:
        return self._config.model.pneumatics.atm_bar_abs

    def _execute(self, job: _Job) -> Any:
        if job.kind == "run":
            return self._execute_run(job.args["cfg"], job.args["rp"], job.args["run_id"])
        rp = resolve(self._config)
        period = self._config.controller.sample_time_s
        self.interlock.set_tick_period(period)
        if job.kind == "valve_test":
            result = run_valve_test(self.io, rp, job.args["plan"], period, self._stop_run, self.heartbeat)
            self._log_event("valve_test", {k: v for k, v in result.items() if k != "samples"})
            return result
        if job.kind == "leak_test":
            result = run_leak_test(self.io, rp, job.args["plan"], period, self._stop_run, self.heartbeat)
            self._log_event("leak_test", {k: v for k, v in result.items() if k != "samples"})
            return result
        if job.kind == "read_channels":
            n = int(job.args["samples"])
            reference = job.args.get("reference_bar_abs")
            # the simulated reference regulator holds both muscles at the known pressure throughout
            hold = getattr(self.rig, "hold_reference_pressures", None) if reference is not None else None
            acc = np.zeros(2)
            self.rig.configure_period(self.idle_period_s)
            self.interlock.set_tick_period(self.idle_period_s)
            for _ in range(n):
                if hold is not None:
                    hold(reference, reference)
                m = self.io.measure()
                self.io.apply(self.io.closed_signals)
                acc += m.volts
            return {"volts": (acc / n).tolist()}
        raise ValueError(f"unknown job {job.kind}")

    def _execute_run(self, cfg: ExperimentConfig, rp: ResolvedParams, run_id: int) -> dict:
        w = self.writer
        self._config = cfg
        rp = ResolvedParams(rp.plant, clamped_controller_params(rp.controller), rp.step_s, rp.substeps, rp.delay_steps)
        self.rig.prepare_run(cfg)
        self.interlock.rebase_encoder()
        self.interlock.set_tick_period(cfg.controller.sample_time_s)
        if self.interlock.limits.encoder_counts_per_rev != self.rig.counts_per_rev:  # sensors.encoder_counts_per_rev
            self.interlock.limits = replace(self.interlock.limits, encoder_counts_per_rev=self.rig.counts_per_rev)
        controller = Controller(rp.controller)
        self._controller = controller
        n_ticks = int(round(cfg.run.duration_s / cfg.controller.sample_time_s))
        w.call("set_status", run_id, "running")
        w.submit("add_event", run_id, 0.0, "start", {"ticks": n_ticks, "period_s": cfg.controller.sample_time_s})
        self._status("started")
        trips_before = self.interlock.trip_count

        def on_chunk(chunk: int, tick0: int, rows: np.ndarray, extra: np.ndarray) -> None:
            w.submit("append_chunk", run_id, chunk, tick0, rows, extra)

        outcome: LoopOutcome = run_experiment(
            self.io, controller, rp, n_ticks, on_chunk=on_chunk, on_telemetry=self.emit,
            stop=self._stop_run, heartbeat=self.heartbeat, run_id=run_id,
        )
        loop = outcome.timing.summary()
        self._last_loop = loop
        t_end = outcome.ticks * cfg.controller.sample_time_s
        if self.interlock.trip_count != trips_before:
            rec = self.interlock.trip_record
            self._last_trip_count = self.interlock.trip_count
            if rec is not None:
                w.submit("add_event", run_id, t_end, "trip", {"reason": rec.reason, **rec.detail})
        status = {"completed": "done", "stopped": "done", "tripped": "aborted", "failed": "failed"}[outcome.end]
        summary = None
        if outcome.ticks > 0 and t_end > cfg.energy.start_s + cfg.controller.sample_time_s:
            energy, rms, mx, ps_mean = evaluate(cfg, outcome.records, outcome.accumulators, cfg.controller.sample_time_s)
            summary = {"energy": energy.as_dict(), "tracking": {"rms_error_deg": rms, "max_error_deg": mx},
                       "ps": {"mean_nm": ps_mean}, "ticks": outcome.ticks, "end": outcome.end}
        else:  # ended before the energy accounting window: no energy figures
            summary = {"energy": None, "tracking": None, "ps": None, "ticks": outcome.ticks, "end": outcome.end}
        if outcome.end == "stopped":
            w.submit("add_event", run_id, t_end, "operator_stop", {})
        if outcome.error:
            w.submit("add_event", run_id, t_end, "error", {"error": outcome.error})
        w.call("set_status", run_id, status, summary, loop)
        return {"run_id": run_id, "status": status, "summary": summary, "loop": loop}

    def _watchdog_tripped(self, stalled_s: float) -> None:
        self._status("trip", reason="watchdog", stalled_s=stalled_s)

    def _log_event(self, kind: str, detail: dict) -> None:
        self.writer.submit("add_event", self._run_id, None, kind, detail)
