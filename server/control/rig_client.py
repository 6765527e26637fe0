"""`RigClient`, the web process's handle on the rig process (server/control/rig_process.py, which
owns the rig). This module imports nothing of the rig service: the child's code is named, not
imported, so the web process loads only this client.

    client = RigClient(backend="sim", data_dir="data").start()   # spawns, waits for ready
    run_id = client.start_run({"trajectory": {"frequency_hz": 2.0}, "run": {"duration_s": 4}})
    for msg in client.telemetry(timeout_s=5):      # decimated ~50 Hz telemetry + status messages
        ...
    client.stop_run(); client.estop(); client.reset()
    client.valve_test(1, "inlet_a")  # -> {"pressure_slope_bar_s", "expected_slope_bar_s", "pass", ...}
    client.health()                  # -> {"state", "pid", "backend", "run_id", "trip", "loop", ...}
    client.shutdown()

RigClient API (thread-safe; any number of threads may call it at once)
- `RigClient(backend="sim"|"nidaq", data_dir=Path, channel_map=None|name|path, seed=0,
  truth=None|PlantTruth)` (truth: the simulated rig's hidden plant model);
  `.start(timeout_s=STARTUP_TIMEOUT_S) -> self` spawns the process and waits for its
  "ready" message (a warm start takes ~1-3 s: the compiled kernels load from numba's cache;
  a first start on an empty cache compiles them, over a minute on a loaded host).
  Call `.start()` again after the process died (e.g. kill -9): it spawns a fresh one, which
  marks the dead one's unfinished runs `aborted`.
- `.pid -> int | None`, `.alive() -> bool`.
- Commands: one method per declaration of server/control/commands.py (its arguments, reply and
  default `timeout_s`; each returns when the process has answered): `start_run(config) -> int`,
  `stop_run() -> bool`, `estop(source)`, `reset()`, `set_gains(kp, kd, ki) -> dict`,
  `valve_test(muscle, signal, **plan)`, `leak_test(**plan)`, `calibration_point(p_bar_abs,
  samples)`, `store_calibration(pressures_bar_abs, volts)`, `rig_check(step, signal, **options)`,
  `record_rig_check(checks)`, `audit(kind, detail, run_id)`, `start_series(plan) -> int`,
  `resume_series(series_id) -> int`, `end_series(how) -> bool`, `health() -> dict`; and
  `shutdown()` (safe state, run aborted, process joined).
- `estop=EstopEndpoint(...)`: the rig process serves its own e-stop listener (`.estop_url` once
  started); `deadman_s`: the rig goes safe when `.beat()` stops for that long while something
  drives the rig, and at once on `.request_safe_stop()` (server/control/deadman.py).
- Errors: `ConfigError` (bad config: .problems name key and range; HTTP 422), `Refused` (not
  allowed now: tripped, busy, unsafe test; HTTP 409), `RigUnavailable` (process dead or
  not answering; HTTP 503), `RigError` (anything else, message included).
- Telemetry: `.telemetry(timeout_s=None)` yields messages until the timeout passes without one
  (None: forever); `.subscribe(maxlen=500) -> queue.Queue` for a consumer of its own (oldest
  dropped when full); `.add_listener(callback)` calls callback(msg) on the client's reader
  thread (keep it short). Messages:
  `{"kind": "telemetry", "run_id": int|None, "tick": int|None, "t_s", "theta_deg",
    "theta_des_deg", "p1_bar", "p2_bar", "p1_des_bar", "p2_des_bar" (gauge bar), "ps_nm",
    "torque_des_nm", "torque_nm", "signals": [8 ints], "tripped": bool}` at ~50 Hz during a run
  (idle: theta_deg, p1_bar, p2_bar, signals, tripped, state at 10 Hz);
  `{"kind": "status", "state": "idle"|"running"|"tripped", "activity", "run_id", "event", ...}`
  on every change (queued, started, run_ended, estop, reset, trip, ...).
"""

from __future__ import annotations

import dataclasses
import importlib
import itertools
import multiprocessing as mp
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from ppam_core.truth import PlantTruth
from server.control.commands import COMMANDS, Command, bind
from server.control.deadman import DEFAULT_DEADMAN_S, DeadmanChannel
from server.control.errors import RigError, RigUnavailable, decode_error
from server.control.estop_listener import EstopEndpoint

TELEMETRY_QUEUE_SIZE = 1000
RIG_PROCESS_MAIN = "server.control.rig_process:rig_process_main"

# A process that dies is reported at once (its pipe closes); this bounds only a live one that never
# gets ready. The first start of an install compiles every kernel: 70 s was measured at load 2.5.
STARTUP_TIMEOUT_S = 600.0


def _spawned(*args: Any) -> None:
    """The spawned process's entry: the rig process's main, found by name in the child."""
    module, name = RIG_PROCESS_MAIN.split(":")
    getattr(importlib.import_module(module), name)(*args)


class RigClient:
    """`claim`: the rig process takes the data directory's owner lock; False when this
    process holds it already (`ppam serve`, so that a restarted controller never races a second
    service for the directory)."""

    def __init__(self, backend: str = "sim", data_dir: Path | str = "data", channel_map: str | None = None,
                 seed: int = 0, claim: bool = True, truth: PlantTruth | None = None,
                 estop: EstopEndpoint | None = None, deadman_s: float | None = None):
        self.backend, self.data_dir, self.claim, self.truth = backend, Path(data_dir), claim, truth
        self.channel_map, self.seed = channel_map, seed
        self.estop_endpoint, self.deadman_s = estop, deadman_s
        self.estop_url: str | None = None  # the rig process's e-stop listener, once started
        self._ctx = mp.get_context("spawn")  # no fork of a threaded web process
        self._deadman = DeadmanChannel.create(self._ctx) if deadman_s is not None else None
        self._proc = None
        self._conn = None
        self._ids = itertools.count(1)
        self._pending: dict[int, Future] = {}
        self._plock = threading.Lock()
        self._send_lock = threading.Lock()
        self._subscribers: list[queue.Queue] = []
        self._listeners: list[Callable[[dict], None]] = []
        self._slock = threading.Lock()
        self._generation = 0

    # -- lifecycle ------------------------------------------------------------------------------------
    def start(self, timeout_s: float = STARTUP_TIMEOUT_S) -> RigClient:
        if self.alive():
            return self
        self._generation += 1
        gen = self._generation
        parent, child = self._ctx.Pipe(duplex=True)
        tq = self._ctx.Queue(TELEMETRY_QUEUE_SIZE)
        ready: Future = Future()
        if self._deadman is not None:
            self._deadman.rearm()
        with self._plock:
            stale, self._pending = self._pending, {0: ready}
        for fut in stale.values():  # calls to the previous process that it will never answer
            if not fut.done():
                fut.set_exception(RigUnavailable("the rig process ended"))
        proc = self._ctx.Process(
            target=_spawned, name="ppam-rig", daemon=True,
            args=(child, tq, self.backend, str(self.data_dir), self.channel_map, self.seed, os.getpid(),
                  self.claim, self.truth, self.estop_endpoint, self._deadman,
                  DEFAULT_DEADMAN_S if self.deadman_s is None else self.deadman_s),
        )
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        threading.Thread(target=self._read_replies, args=(parent, gen), name="ppam-client-replies", daemon=True).start()
        threading.Thread(target=self._read_telemetry, args=(tq, gen), name="ppam-client-telemetry", daemon=True).start()
        try:
            self.estop_url = (ready.result(timeout_s) or {}).get("estop_url")
        except FutureTimeout:
            self._kill()
            raise RigUnavailable(f"the rig process was not ready within {timeout_s:g} s") from None
        except Exception:
            self._kill()
            raise
        if self.estop_endpoint is not None and self.estop_endpoint.port == 0 and self.estop_url:
            # "any free port" is chosen once: a restarted rig process listens where scripts were told
            self.estop_endpoint = dataclasses.replace(self.estop_endpoint, port=urlsplit(self.estop_url).port)
        return self

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def shutdown(self, timeout_s: float = 10.0) -> None:
        if self._proc is None:
            return
        if self.alive():
            try:
                self._call("shutdown", {}, timeout_s)
            except (RigUnavailable, RigError):
                pass
            self._proc.join(timeout_s)
        self._kill()

    def _kill(self) -> None:
        proc = self._proc
        if proc is not None and proc.is_alive():
            proc.terminate()
            proc.join(5.0)
        if self._conn is not None:
            self._conn.close()
        self._proc = None
        self._generation += 1  # stops this process's reader threads

    # -- the deadman (server/control/deadman.py) -------------------------------------------------------
    def beat(self) -> None:
        """This process is alive (call at a fixed rate from the loop whose liveness matters)."""
        if self._deadman is not None:
            self._deadman.beat()

    def request_safe_stop(self) -> None:
        """This process is stopping: the rig process puts the rig in the safe state within ~25 ms.
        Async-signal-safe (one store into shared memory): call it from a signal handler."""
        if self._deadman is not None:
            self._deadman.request_stop()

    def set_estop_sessions(self, sessions: list[tuple[str, str, float]]) -> None:
        """The login sessions the e-stop listener accepts ([(sha256 of the id, name, expiry wall
        time)]). Sent without waiting for the answer: a session change never waits on the rig."""
        if self.estop_endpoint is None or not self.alive():
            return
        try:
            with self._send_lock:
                self._conn.send((next(self._ids), "estop_sessions", {"sessions": sessions}))
        except (OSError, BrokenPipeError, AttributeError):
            pass  # the process is gone: its successor gets the sessions when it starts

    # -- plumbing -------------------------------------------------------------------------------------
    def _read_replies(self, conn, gen: int) -> None:
        while gen == self._generation:
            try:
                req_id, ok, payload = conn.recv()
            except (EOFError, OSError):
                break
            with self._plock:
                fut = self._pending.pop(req_id, None)
            if fut is None:
                continue
            if ok:
                fut.set_result(payload)
            else:
                fut.set_exception(decode_error(payload))
        with self._plock:  # the process is gone: nobody will answer
            if gen != self._generation:
                return  # start() has already replaced (and failed) this process's pending calls
            pending, self._pending = self._pending, {}
        for fut in pending.values():
            if not fut.done():
                fut.set_exception(RigUnavailable("the rig process ended"))

    def _read_telemetry(self, tq, gen: int) -> None:
        while gen == self._generation:
            try:
                msg = tq.get(timeout=0.2)
            except queue.Empty:
                if self._proc is None or not self._proc.is_alive():
                    if tq.empty():
                        break
                continue
            except (EOFError, OSError, ValueError):
                break
            with self._slock:
                subs, listeners = list(self._subscribers), list(self._listeners)
            for q in subs:
                _put_dropping_oldest(q, msg)
            for cb in listeners:
                try:
                    cb(msg)
                except Exception:  # noqa: BLE001 - a bad listener must not stop telemetry
                    pass

    def _call(self, name: str, kwargs: dict, timeout_s: float = 10.0) -> Any:
        if not self.alive():
            raise RigUnavailable("the rig process is not running (start() it)")
        req_id = next(self._ids)
        fut: Future = Future()
        with self._plock:
            self._pending[req_id] = fut
        try:
            with self._send_lock:
                self._conn.send((req_id, name, kwargs))
        except (OSError, BrokenPipeError) as exc:
            with self._plock:
                self._pending.pop(req_id, None)
            raise RigUnavailable(f"the rig process is not reachable: {exc}") from None
        try:
            return fut.result(timeout_s)
        except TimeoutError:
            with self._plock:
                self._pending.pop(req_id, None)
            raise RigUnavailable(f"no answer to '{name}' within {timeout_s:g} s") from None

    # -- commands: one method per declaration of server/control/commands.py (added below the class) --

    # -- telemetry ------------------------------------------------------------------------------------
    def subscribe(self, maxlen: int = 500) -> queue.Queue:
        q: queue.Queue = queue.Queue(maxlen)
        with self._slock:
            self._subscribers.append(q)
        return q

    def unsubscribe(self, q: queue.Queue) -> None:
        with self._slock:
            if q in self._subscribers:
                self._subscribers.remove(q)

    def add_listener(self, callback: Callable[[dict], None]) -> None:
        with self._slock:
            self._listeners.append(callback)

    def telemetry(self, timeout_s: float | None = None) -> Iterator[dict]:
        q = self.subscribe()
        try:
            while True:
                try:
                    yield q.get(timeout=timeout_s)
                except queue.Empty:
                    return
        finally:
            self.unsubscribe(q)

    def __enter__(self) -> RigClient:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.shutdown()


def _put_dropping_oldest(q: queue.Queue, msg: dict) -> None:
    while True:
        try:
            q.put_nowait(msg)
            return
        except queue.Full:
            try:
                q.get_nowait()
            except queue.Empty:
                pass


def wait_for(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
    """Poll until predicate() or the timeout; used by callers waiting on run status."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


def _command_method(cmd: Command) -> Callable[..., Any]:
    def method(self: RigClient, *args: Any, timeout_s: float = cmd.timeout_s, **kwargs: Any) -> Any:
        answer = self._call(cmd.name, bind(cmd, args, kwargs), timeout_s)
        return answer if cmd.reply is None else cmd.reply(answer)

    method.__name__ = method.__qualname__ = cmd.name
    method.__doc__ = f"{cmd.name}({', '.join(cmd.args)}{', **options' if cmd.extra_kwargs else ''}): {cmd.doc}"
    return method


for _cmd in COMMANDS:
    setattr(RigClient, _cmd.name, _command_method(_cmd))
