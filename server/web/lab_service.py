"""What the web process can do, in one place, for both the REST API and the viser dashboard:
runs, series' commands and procedures through the rig process, the e-stop, the control lease
and the audit trail, over the configuration store (config_store.py) and the run repository
(run_repository.py, the downloads).

Audit: every operator action (config change, lease take-over, start, stop, reset, gains,
valve test, identification, use as model) is sent to the rig process, the only database writer, as an `audit` event
`{"action", "who", ...}`: into the active run's events, or rig-level (GET /api/events) when no
run is active. The e-stop is audited by the controller itself (`estop` event, `source` = who).

Errors are typed so that each front end phrases them its own way (HTTP status, notification):
`Invalid` (422, lists the problems naming field and range), `Conflict` (409), `NotFound`
(404), `LeaseHeld` (409, from server.web.lease).
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ppam_core.config import (
    ConfigError,
    ExperimentConfig,
)
from ppam_core.identification.menu import entry_for, with_values
from server.control.plans import LeakTestPlan, ValveTestPlan
from server.runs.identification_job import MAX_RUNS, IdentificationRequest, RunsIdentification, identify_runs, web_problems
from server.web.auth import Principal
from server.web.config_store import ConfigStore
from server.web.errors import Conflict, Invalid, NotFound, StorageFailed, Unavailable
from server.web.health_cache import HealthCache
from server.web.lease import ControlLease, LeaseHeld, LeaseState
from server.web.run_repository import RunRepository
from server.web.study_pool import StudyPool
from server.web.telemetry_hub import TelemetryHub
from server.web.work_gate import WorkGate

__all__ = ["Conflict", "Invalid", "LabService", "LeaseHeld", "NotFound", "StorageFailed", "Unavailable"]

log = logging.getLogger("ppam.web")
CALIBRATION_FILE = "calibration.json"  # written by the rig process (hardware/calibration.py)


@dataclass(frozen=True)
class WebActivity:
    """Work of the web process that must not overlap a run (a stiffness sweep from the
    dashboard, a model identification: on a small machine it would take the real-time loop's CPU)."""

    what: str
    who: str
    started: float  # wall clock (s)
    cancel_hint: str = ""  # how to stop it early, if it can be


# The rig as the web process drives it: a RigClient (the rig process, `ppam serve`) or a
# RigService in this process (tests, scripts); either has one method per command of
# server/control/commands.py, the one list of them.
RigCommands = Any


IDENTIFICATION = "model identification"
# Records per identification from the web: the fit's dense Jacobian has 3 rows per sample and 3
# columns per 0.5 s window, ~72 kB x T^2 (T s of records at 2 ms): 260 MB at 60 s, in this process.
MAX_IDENTIFY_S = 60.0


class LabService(ConfigStore, RunRepository):
    """The rig facade (commands leased and audited), the web-side activities, the lease and the
    audit, over the configuration store (server/web/config_store.py) and the run repository
    (server/web/run_repository.py)."""

    def __init__(self, data_dir: Path, controller: RigCommands, backend: str, hub: TelemetryHub | None = None,
                 lease: ControlLease | None = None, refused: tuple[type[BaseException], ...] = (),
                 unavailable: tuple[type[BaseException], ...] = (),
                 storage_failed: tuple[type[BaseException], ...] = ()):
        ConfigStore.__init__(self, data_dir)
        RunRepository.__init__(self, data_dir)
        self.controller = controller
        self.backend = backend
        self.hub = hub or TelemetryHub()
        self.lease = lease or ControlLease()
        # the controller's "not now" exception types (e.g. rig_service.Refused) -> 409
        self._refused = refused
        self._unavailable = unavailable  # e.g. controller_process.RigUnavailable -> 503
        self._storage_failed = storage_failed  # e.g. storage.StorageError (a full disk) -> 507
        self._lock = threading.Lock()
        self.study_pool = StudyPool()  # the dashboard's sweeps and the identifications
        self._activity: WebActivity | None = None
        self._activity_lock = threading.Lock()
        self.health_extras: Callable[[], dict] | None = None  # e.g. the supervisor's restart count
        self.health_cache = HealthCache(lambda: self.controller.health())  # started by build_web_process
        self.expensive = WorkGate()  # comparisons with the simulation, PDF reports

    def update_config(self, partial: dict[str, Any], who: Principal, strict: bool = False) -> ExperimentConfig:
        self.require_lease(who)
        with self._lock:
            old = self._config
            cfg = self.preview_update(partial, strict)
            self._save_config(cfg)  # first the file: if it fails, nothing has changed
            self._config = cfg
        self._audit_config("config_patch", old, cfg, who)
        return cfg

    def replace_config(self, document: dict[str, Any], who: Principal, strict: bool = False) -> ExperimentConfig:
        self.require_lease(who)
        cfg = self.validate(document, strict)
        with self._lock:
            old = self._config
            self._save_config(cfg)
            self._config = cfg
        self._audit_config("config_put", old, cfg, who)
        return cfg

    def _audit_config(self, action: str, old: ExperimentConfig, new: ExperimentConfig, who: Principal) -> None:
        changed = config_changes(old.model_dump(mode="json"), new.model_dump(mode="json"))
        if changed:
            self.audit(action, who, changed=changed)

    # -- audit --------------------------------------------------------------------------------------
    def audit(self, action: str, who: Principal, run_id: int | None = None, **detail: Any) -> None:
        """Best effort: an audit that cannot be written (controller restarting) is logged here and
        never undoes or blocks the action it describes."""
        write = getattr(self.controller, "audit", None)
        if write is None:
            return
        try:
            write("audit", {"action": action, **who_detail(who), **detail}, run_id=run_id)
        except Exception as exc:  # noqa: BLE001
            log.warning("audit %s by %s not stored: %s", action, who.name, exc)

    # -- work of the web process that excludes runs ------------------------------------------------
    def begin_activity(self, what: str, who: Principal, cancel_hint: str = "") -> None:
        with self._activity_lock:
            if self._activity is not None:
                raise Conflict(self._busy_text())
            if self.active_run_id() is not None or self.series_running():
                raise Conflict(f"a run or series is active: the {what} would compete with the real-time loop; "
                               "wait for it to end")
            self._activity = WebActivity(what, who.name, time.time(), cancel_hint)

    def end_activity(self) -> None:
        with self._activity_lock:
            self._activity = None

    @property
    def activity(self) -> WebActivity | None:
        return self._activity

    def refuse_if_busy(self) -> None:
        """Conflict naming what runs (who, since when) while a web-side activity excludes runs and tests."""
        if self._activity is not None:
            raise Conflict(self._busy_text())

    def _busy_text(self) -> str:
        a = self._activity
        assert a is not None
        since = time.strftime("%H:%M:%S", time.localtime(a.started))
        return f"a {a.what} started by {a.who} at {since} is running: wait for it to finish{a.cancel_hint}"

    def take_lease(self, who: Principal, force: bool = False) -> LeaseState:
        """Take (or renew) the control lease; `force` takes it over from its holder. Audited:
        `lease_take` when it was free, `lease_takeover` (with `previous_holder`) when forced.
        Returns the lease as it was before (its holder is the one to tell about a take-over)."""
        before = self.lease.state()
        if not self.lease.acquire(who.id, force=force, name=who.name):
            self.lease.require(who.id, who.name)  # raises LeaseHeld naming the holder
        self._audit_lease_change(who, before, implicit=False)
        return before

    def require_lease(self, who: Principal) -> None:
        """Every controlling action: take the lease when free (audited), renew it if `who` holds
        it, else LeaseHeld (409)."""
        before = self.lease.state()
        self.lease.require(who.id, who.name)
        self._audit_lease_change(who, before, implicit=True)

    def _audit_lease_change(self, who: Principal, before: LeaseState, implicit: bool) -> None:
        if before.holder_id is None:
            self.audit("lease_take", who, implicit=implicit)
        elif before.holder_id != who.id:
            self.audit("lease_takeover", who, previous_holder=before.holder)

    def release_lease(self, who: Principal) -> bool:
        released = self.lease.release(who.id)
        if released:
            self.audit("lease_release", who)
        return released

    def logout(self, who: Principal) -> None:
        """A session that logs out hands the lease back at once (not after its TTL)."""
        released = self.lease.release(who.id)
        self.audit("logout", who, released_lease=released)

    # -- control ------------------------------------------------------------------------------------
    def _call(self, fn, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ConfigError as exc:
            raise Invalid(exc.problems) from None
        except self._refused as exc:
            raise Conflict(str(exc)) from None
        except self._unavailable as exc:
            raise Unavailable(str(exc)) from None
        except self._storage_failed as exc:
            raise StorageFailed(str(exc)) from None
        finally:
            self.health_cache.refresh_now()  # whoever reads health next sees what this command did

    def start_run(self, partial: dict[str, Any], who: Principal, strict: bool = False) -> int:
        """Validate the current config + `partial` completely before anything starts."""
        self.require_lease(who)
        cfg = self.preview_update(partial, strict)
        self.refuse_if_busy()
        run_id = int(self._call(self.controller.start_run, cfg.model_dump(mode="json")))
        log.info("run %s started by %s", run_id, who.name)
        self.audit("start_run", who, run_id=run_id, overrides=partial)
        return run_id

    def stop_run(self, run_id: int, who: Principal) -> None:
        self.require_lease(who)
        rec = self.get_run(run_id)
        if rec["status"] not in ("queued", "running") or self.active_run_id() != run_id:
            raise Conflict(f"run {run_id} is {rec['status']}, not running")
        if not self._call(self.controller.stop_run):
            raise Conflict(f"run {run_id} is not running")
        self.audit("stop_run", who, run_id=run_id)

    def estop(self, who: Principal) -> None:
        """Not leased: anybody logged in may stop the rig."""
        self._call(self.controller.estop, source=who.name)

    def reset(self, who: Principal) -> None:
        self.require_lease(who)
        self._call(self.controller.reset)
        self.audit("reset", who)

    def set_gains(self, kp: float, kd: float, ki: float, who: Principal) -> dict:
        """Into the running controller now, and into the configuration for the next run."""
        self.require_lease(who)
        # the file first: on a full disk this answers 507 before the running controller has changed
        self.update_config({"controller": {"kp": kp, "kd": kd, "ki": ki}}, who)
        result = self._call(self.controller.set_gains, kp, kd, ki)
        self.audit("set_gains", who, kp=kp, kd=kd, ki=ki, applied_to_run=bool(result.get("applied_to_run")))
        return result

    def valve_test(self, req: ValveTestPlan, who: Principal) -> dict:
        self.require_lease(who)
        self.refuse_if_busy()
        try:
            result = self._call(self.controller.valve_test, req.muscle, req.signal,
                                **req.model_dump(exclude={"muscle", "signal"}, exclude_none=True))
        except ValueError as exc:  # e.g. a signal name the rig does not have
            raise Invalid([str(exc)]) from None
        from server.runs.identification_records import valve_test_conductance  # scipy: only when needed

        result["conductance"] = valve_test_conductance(self.data_dir, result)
        self.audit("valve_test", who, muscle=req.muscle, signal=req.signal, pulses=req.pulses,
                   pulse_s=req.pulse_s, gap_s=req.gap_s, passed=bool(result.get("pass")))
        return result

    def leak_test(self, plan: LeakTestPlan, who: Principal) -> dict:
        """Both muscles filled to `fill_bar_abs`, every valve closed for `hold_s`; the judged
        muscle's pressure slope (of P (V/V0)^n, bar/s) against the tolerance."""
        self.require_lease(who)
        self.refuse_if_busy()
        try:
            result = self._call(self.controller.leak_test, **plan.model_dump())
        except ValueError as exc:
            raise Invalid([str(exc)]) from None
        self.audit("leak_test", who, muscle=plan.muscle, fill_bar_abs=plan.fill_bar_abs, hold_s=plan.hold_s,
                   passed=bool(result.get("pass")), pressure_slope_bar_s=result.get("pressure_slope_bar_s"))
        return result

    def calibrate(self, pressures_bar_abs: list[float], who: Principal,
                  before_point: Callable[[float], bool] | None = None, samples: int = 50) -> dict:
        """`ppam calibrate`'s procedure through the rig process: at each known pressure
        (`before_point(p)` first: the operator sets the reference gauge on a real rig; False
        cancels, nothing stored) read both channels; then fit, store and use the calibration."""
        self.require_lease(who)
        self.refuse_if_busy()
        if len(pressures_bar_abs) < 2 or len(set(pressures_bar_abs)) < 2:
            raise Invalid(["calibration pressures: at least 2 distinct known pressures (bar abs)"])
        bad = [p for p in pressures_bar_abs if not 1.0 <= p <= 4.0]
        if bad:
            raise Invalid([f"calibration pressures {bad}: each in [1, 4] bar abs"])
        volts = []
        for p in pressures_bar_abs:
            if before_point is not None and not before_point(p):
                raise Conflict("calibration cancelled: nothing stored")
            volts.append(self._call(self.controller.calibration_point, p, samples)["volts"])
        result = self._call(self.controller.store_calibration, list(pressures_bar_abs), volts)
        self.audit("calibrate", who, pressures_bar_abs=list(pressures_bar_abs), path=result.get("path"))
        return result

    def stored_calibration(self) -> dict | None:
        """The data directory's calibration.json as stored, or None (the channel map's nominal is used)."""
        path = self.data_dir / CALIBRATION_FILE
        try:
            return json.loads(path.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            return {"error": f"{path}: {exc}"}
    def rig_check(self, step: str, signal: str | None, who: Principal) -> list[dict]:
        """One step of the bring-up check (the operator holding the lease confirmed it)."""
        self.require_lease(who)
        checks = self._call(self.controller.rig_check, step, signal)
        self.audit("rig_check_step", who, step=step, signal=signal, passed=all(c["pass"] for c in checks))
        return checks

    def record_rig_check(self, checks: list[dict], who: Principal) -> dict:
        self.require_lease(who)
        doc = self._call(self.controller.record_rig_check, checks)
        self.audit("rig_check", who, passed=doc["pass"])
        return doc

    # -- model identification --------------------------------------------------------------
    def identify(self, run_ids: Sequence[int], params: Sequence[str], bounds: Mapping[str, Sequence[float]],
                 who: Principal, progress: Callable[[int, int], None] | None = None) -> RunsIdentification:
        """`ppam identify --run` on this data directory, the current configuration as the nominal
        model (what "Use as model" then changes). It holds the rig like a sweep (no run or test
        meanwhile: its CPU would be the real-time loop's) and needs the lease for that; the
        replays run in one worker process, so this process (event loop, e-stop) stays responsive."""
        self.require_lease(who)
        try:
            request = IdentificationRequest.parse(list(params), list(bounds.items()))
        except ConfigError as exc:
            raise Invalid(web_problems(exc.problems)) from None
        if not 1 <= len(run_ids) <= MAX_RUNS:
            raise Invalid([f"runs: give 1 to {MAX_RUNS} run ids (GET /api/runs)"])
        repeated = sorted({r for r in run_ids if list(run_ids).count(r) > 1})
        if repeated:
            raise Invalid([f"runs: run {repeated[0]} is repeated"])
        total_s = sum(self._recorded_s(run_id) for run_id in run_ids)  # NotFound (404) names a missing run
        if total_s > MAX_IDENTIFY_S:
            raise Invalid([f"runs: {total_s:.0f} s of records in all; at most {MAX_IDENTIFY_S:g} s per identification "
                           "from the web (the fit's memory grows with the square of it: use ppam identify for more)"])
        self.begin_activity(IDENTIFICATION, who)
        try:
            done = identify_runs(self.data_dir, list(run_ids), request, self.study_pool.executor(), progress,
                                 base=self._config)
        except ConfigError as exc:  # a run too short, bounds that exclude the nominal value, ...
            raise Invalid(web_problems(exc.problems)) from None
        finally:
            self.end_activity()
        result = done.result
        self.audit("identify", who, runs=list(run_ids), params=[e.key for e in request.entries],
                   values=result.values(identifiable_only=False), wall_s=round(result.wall_s, 2))
        return done

    def _recorded_s(self, run_id: int) -> float:
        st, rec = self._run_record(run_id)
        ts = float(rec.config.get("controller", {}).get("sample_time_s", ExperimentConfig().controller.sample_time_s))
        with self._store_lock:
            return st.sample_count(run_id) * ts

    def use_identified_model(self, values: Mapping[str, float], who: Principal) -> ExperimentConfig:
        """Identified values (menu keys, e.g. `model.pneumatics.valve_c_scale[2]`) into the
        configuration, validated by its schema; audited as `use_identified_model` with the values.
        A refused key or value changes nothing."""
        self.require_lease(who)
        if not values:
            raise Invalid(["values: give at least one identified value (key: value)"])
        problems = []
        for key in values:
            try:
                entry_for(key)
            except ConfigError as exc:
                problems += [p.replace("--params ", "values ", 1) for p in exc.problems]
        if problems:
            raise Invalid(problems)
        with self._lock:
            old = self._config
            try:
                cfg = with_values(old, {k: float(v) for k, v in values.items()})
            except ConfigError as exc:
                raise Invalid(exc.problems) from None
            self._save_config(cfg)
            self._config = cfg
        self.audit("use_identified_model", who, values=dict(values),
                   changed=config_changes(old.model_dump(mode="json"), cfg.model_dump(mode="json")))
        return cfg

    # -- reading ------------------------------------------------------------------------------------
    def health(self) -> dict:
        ctl, ok = self.health_cache.get()
        lease = self.lease.state()
        if self.storage_error is not None:
            self._probe_storage()
        ctl_storage = (ctl.get("storage") or {}).get("state")
        storage = "error" if self.storage_error or ctl_storage == "error" else ctl_storage or "unknown"
        return {
            "status": "ok" if ok else "degraded",
            "storage": storage,
            "storage_error": self.storage_error or (ctl.get("storage") or {}).get("error"),
            "backend": self.backend,
            "web_pid": os.getpid(),
            "controller_pid": ctl.get("pid"),
            "estop_url": ctl.get("estop_url"),
            "controller": ctl,
            "telemetry": {"rate_hz": round(self.hub.rate_hz(), 2), "received": self.hub.received,
                          "websocket_viewers": self.hub.subscriber_count(), "max_viewers": self.hub.max_viewers,
                          "viewers_dropped": self.hub.viewers_dropped, "viewers_refused": self.hub.viewers_refused},
            "lease": {"holder": lease.holder, "remaining_s": round(lease.remaining_s, 1)},
            "web_activity": None if self._activity is None else {
                "what": self._activity.what, "who": self._activity.who, "started": self._activity.started},
            **(self.health_extras() if self.health_extras else {}),
        }

    def series_running(self) -> bool:
        """A series holds the rig (between its runs too, while the pendulum rests)."""
        return self.health_cache.get()[0].get("activity") == "series"

    def active_run_id(self) -> int | None:
        try:
            rid = self.controller.health().get("run_id")
        except Exception:  # noqa: BLE001
            return None
        return None if rid is None else int(rid)

    def close(self) -> None:
        self.health_cache.stop()
        self.study_pool.close()
        self.close_store()


def who_detail(who: Principal) -> dict[str, str]:
    """`who` (the operator name) in an audit entry, and the session it came from."""
    return {"who": who.name, **({"session": who.id} if who.kind == "session" else {})}


def config_changes(old: dict, new: dict, prefix: str = "") -> dict[str, list]:
    """{dotted key: [old, new]} for every leaf that differs (lists compared whole)."""
    out: dict[str, list] = {}
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        name = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            out.update(config_changes(a, b, name + "."))
        elif a != b:
            out[name] = [a, b]
    return out
