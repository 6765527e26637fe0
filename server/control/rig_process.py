"""The rig process: it owns the rig and runs the rig service (server/control/rig_service.py);
the web process reaches it through `server.control.rig_client.RigClient`.

The process: one command pipe (requests with ids, answered out of order so a long valve test
does not hold up health()), one bounded telemetry queue (the loop never blocks on it: when it
is full, telemetry is dropped and counted). If the parent process disappears (pipe closed or
re-parented) it trips the interlock (safe state: vented), ends the run `aborted`, and exits,
within ~0.2 s of noticing (it checks every 0.1 s).

Beside the service, and never waiting on the web process: the e-stop listener
(server/control/estop_listener.py, its own socket and thread) and the deadman on the web process
(server/control/deadman.py: a run or procedure going while the parent stops beating ends
`aborted` with `web_lost`; the parent's SIGTERM puts the rig in the safe state at once).
"""

from __future__ import annotations

import os
import queue
import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hardware.factory import make_rig
from ppam_core.truth import PlantTruth
from server.control.commands import COMMANDS
from server.control.deadman import DEFAULT_DEADMAN_S, Deadman, DeadmanChannel
from server.control.errors import encode_error
from server.control.estop_listener import EstopEndpoint, EstopListener
from server.control.rig_service import RigService
from server.datadir import StartRefused
from server.heap import freeze_loaded_heap

PARENT_CHECK_S = 0.1


def rig_process_main(conn, telemetry_q, backend: str, data_dir: str, channel_map: str | None, seed: int,
                     parent_pid: int, claim: bool = True, truth: PlantTruth | None = None,
                     estop: EstopEndpoint | None = None, deadman: DeadmanChannel | None = None,
                     deadman_s: float = DEFAULT_DEADMAN_S) -> None:
    # Ctrl-C reaches the whole process group: the parent decides when this process ends (it
    # sends "shutdown"), so the run ends through one path, never by a KeyboardInterrupt here.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    send_lock = threading.Lock()
    dropped = [0]

    def send(msg: tuple) -> None:
        with send_lock:
            try:
                conn.send(msg)
            except (OSError, EOFError, BrokenPipeError):
                pass

    def emit(msg: dict) -> None:
        try:
            telemetry_q.put_nowait(msg)
        except queue.Full:
            dropped[0] += 1

    try:
        from hardware.channel_map import DEFAULT_MAP, load_channel_map

        rig = make_rig(backend, channel_map, seed, truth)
        try:
            svc = RigService(rig, Path(data_dir), emit=emit, channel_map=load_channel_map(channel_map or DEFAULT_MAP),
                             claim=claim).start()
        except BaseException:
            rig.close()
            raise
        try:  # e.g. its port taken: refused like any other start failure
            listener = start_estop_listener(svc, estop) if estop is not None else None
        except BaseException:
            svc.shutdown("startup failed")
            raise
    except BaseException as exc:  # noqa: BLE001 - report and leave; nothing is running yet
        send((0, False, encode_error(exc)))
        return
    watch = (Deadman(deadman, deadman_s, busy=lambda: svc.activity is not None, on_lost=svc.web_lost,
                     on_stop=svc.stop_requested).start() if deadman is not None else None)
    estop_url = listener.url if listener is not None else None
    freeze_loaded_heap()  # the loop's collection before each run then walks only what came since
    locked = lock_memory()
    send((0, True, {"pid": os.getpid(), "stale_runs_aborted": svc.stale_runs_aborted, "memory_locked": locked,
                    "estop_url": estop_url}))

    commands: dict[str, Callable[..., Any]] = {c.name: getattr(svc, c.name) for c in COMMANDS}
    commands["health"] = lambda: {**svc.health(), "telemetry_dropped": dropped[0], "memory_locked": locked,
                                  "estop_url": estop_url, "deadman_s": deadman_s if watch is not None else None}
    if listener is not None:
        commands["estop_sessions"] = listener.set_sessions
    long_running = {c.name for c in COMMANDS if c.long_running}

    def answer(req_id: int, fn: Callable[..., Any], kwargs: dict) -> None:
        try:
            send((req_id, True, fn(**kwargs)))
        except BaseException as exc:  # noqa: BLE001 - every error goes back to the caller
            send((req_id, False, encode_error(exc)))

    reason = "shutdown"
    try:
        while True:
            if os.getppid() != parent_pid:
                reason = "parent_lost"
                break
            try:
                if not conn.poll(PARENT_CHECK_S):
                    continue
                req_id, name, kwargs = conn.recv()
            except (EOFError, OSError):
                reason = "parent_lost"  # the parent's end of the pipe is gone
                break
            if name == "shutdown":
                send((req_id, True, None))
                break
            fn = commands.get(name)
            if fn is None:
                send((req_id, False, {"type": "RigError", "message": f"unknown command '{name}'"}))
            elif name in long_running:
                threading.Thread(target=answer, args=(req_id, fn, kwargs), daemon=True).start()
            else:
                answer(req_id, fn, kwargs)
    finally:
        if reason == "parent_lost":
            svc.estop(source="parent_lost")
        if watch is not None:
            watch.close()
        svc.shutdown(reason)
        if listener is not None:
            listener.close()
        telemetry_q.close()


def start_estop_listener(svc: RigService, endpoint: EstopEndpoint) -> EstopListener:
    """Refused (StartRefused: the CLI prints one line, exits 2) when its port cannot be had."""
    def estop(source: str) -> dict:
        svc.estop(source=source)
        st = svc.safety_state()
        return {"state": st["state"], "trip": st["trip"]}

    def audit(kind: str, detail: dict) -> None:
        svc.audit(kind, detail)

    try:
        listener = EstopListener(endpoint, estop=estop, state=svc.safety_state, audit=audit)
    except OSError as exc:
        raise StartRefused(f"the e-stop listener cannot listen on {endpoint.host}:{endpoint.port} "
                           f"({exc.strerror or exc}): pass --estop-port N (0: any free port)") from None
    return listener.start()


def lock_memory() -> bool:
    """mlockall(MCL_CURRENT) once everything is loaded: the interpreter, numpy/numba code and the
    compiled kernels stay resident. Without it the kernel may page out cold file-backed pages
    (this VM's DAMON "pageout" scheme does, proactively) and the next tick that touches one waits
    for a major page fault: 45 ms compute ticks and watchdog trips under tests/test_load.py.
    Best effort: False where not permitted (no CAP_IPC_LOCK and a small RLIMIT_MEMLOCK)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.mlockall(1) == 0  # MCL_CURRENT
    except (OSError, AttributeError):
        return False
