"""The web process of `ppam serve`, put together: the rig process (spawned and kept
alive), the telemetry hub, the lab service, the viser dashboard and the FastAPI app.

A supervisor thread restarts the rig process if it dies (kill -9, crash): the new one
marks the dead one's unfinished runs `aborted` and the service carries on; health shows the
new controller_pid.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from fastapi import FastAPI

from hardware.owner_lock import OwnerLock
from ppam_core.truth import PlantTruth
from server.control.deadman import DEFAULT_DEADMAN_S, beat_period_s
from server.control.errors import Refused, RigUnavailable
from server.control.estop_listener import EstopEndpoint
from server.control.rig_client import RigClient
from server.datadir import StartRefused, claim_data_dir
from server.runs.storage import DB_FILE, StorageError, check_database, damaged_message
from server.web.app import create_app
from server.web.auth import Authenticator, OperatorToken, cookie_name
from server.web.dashboard import Dashboard
from server.web.host_check import AllowedHosts
from server.web.lab_service import LabService
from server.web.relay import ViserRelay, ViserSessions
from server.web.telemetry_hub import TelemetryHub, max_viewers_from_env

if TYPE_CHECKING:  # the SDK's native library: only a service with --foxglove-port loads it
    from server.web.foxglove_bridge import FoxgloveBridge

log = logging.getLogger("ppam.web")
SUPERVISE_S = 0.5


@dataclass
class WebProcess:
    app: FastAPI
    service: LabService
    client: RigClient
    dashboard: Dashboard | None
    owner: OwnerLock | None = None  # the data directory's lock, held for this process's life
    restarts: int = 0
    foxglove: FoxgloveBridge | None = None  # `--foxglove-port`: the live telemetry for Foxglove/PlotJuggler
    _stop: threading.Event | None = None

    def supervise(self) -> None:
        self._stop = threading.Event()
        threading.Thread(target=self._supervisor, name="ppam-supervisor", daemon=True).start()

    def _supervisor(self) -> None:
        assert self._stop is not None
        while not self._stop.wait(SUPERVISE_S):
            if not self.client.alive():
                log.warning("rig process ended: starting a new one")
                # counted before start(): health must never show the new pid with the old count
                self.restarts += 1
                try:
                    self.client.start()
                except Exception:  # noqa: BLE001 - try again next round
                    self.restarts -= 1
                    log.exception("controller restart failed")
                    continue
                self.push_sessions()

    def push_sessions(self) -> None:
        """The login sessions, to the e-stop listener of the (new) rig process."""
        auth = self.app.state.auth
        self.client.set_estop_sessions(auth.sessions.digests())

    def close(self) -> None:
        if self._stop is not None:
            self._stop.set()
        if self.foxglove is not None:
            self.foxglove.close()
        if self.dashboard is not None:
            self.dashboard.stop()
        self.client.shutdown()
        self.service.close()
        if self.owner is not None:
            self.owner.release()


def build_web_process(data_dir: Path, backend: str, token: OperatorToken, with_dashboard: bool = True,
                      seed: int = 0, owner: OwnerLock | None = None, bind_host: str = "127.0.0.1",
                      truth: PlantTruth | None = None, port: int = 8000, estop_port: int | None = None,
                      deadman_s: float = DEFAULT_DEADMAN_S, foxglove_port: int | None = None) -> WebProcess:
    """Refuses (StartRefused) before anything runs when the data directory is in use or its
    config.toml does not validate, and when the controller cannot start on it (damaged runs.sqlite).
    `owner`: the directory's lock if the caller took it already; this process owns the directory,
    its rig processes work under it. `truth`: the simulated rig's hidden plant model. `port`: the
    public port; `estop_port`: the rig process's e-stop listener (default port + 1, 0 = any free);
    `deadman_s`: how long the rig process waits for this process's event loop while a run goes;
    `foxglove_port`: serve the live telemetry over Foxglove's WebSocket protocol there, on `bind_host`
    (None: not at all; 0: any free port)."""
    owner = owner or claim_data_dir(data_dir)
    hosts = AllowedHosts.from_env(bind_host)
    default_estop = port + 1 if port else 0  # --port 0 (any free one): the listener takes any free one too
    bridge: FoxgloveBridge | None = None
    endpoint = EstopEndpoint(host=bind_host, port=default_estop if estop_port is None else estop_port,
                             dashboard_port=port, token=token.value, cookie_name=cookie_name(port),
                             allowed_hosts=hosts.names, any_ip=hosts.any_ip)
    try:
        client = RigClient(backend=backend, data_dir=data_dir, seed=seed, claim=False, truth=truth,
                           estop=endpoint, deadman_s=deadman_s)
        hub = TelemetryHub(max_viewers=max_viewers_from_env())
        service = LabService(data_dir, client, backend, hub, refused=(Refused,), unavailable=(RigUnavailable,),
                             storage_failed=(StorageError,))
        db = data_dir / DB_FILE
        problems = check_database(db)  # before a controller is spawned (it checks again, for itself)
        if problems:
            raise StartRefused(damaged_message(db, problems))
        if foxglove_port is not None:  # before the rig process: a port in use is refused with nothing started
            from server.web.foxglove_bridge import FoxgloveBridge

            bridge = FoxgloveBridge(hub, bind_host, foxglove_port)
        client.start()
    except BaseException:
        if bridge is not None:
            bridge.close()
        owner.release()
        raise
    client.add_listener(hub.publish)
    client.add_listener(lambda msg: service.health_cache.poke() if msg.get("kind") == "status" else None)
    service.health_cache.start()
    sessions = ViserSessions()
    auth = Authenticator(token, port=port)
    auth.sessions.on_change = client.set_estop_sessions
    dashboard = (Dashboard(service, sessions, still_valid=auth.still_valid,
                           logout=lambda who: auth.sessions.revoke_principal(who.id))
                 if with_dashboard else None)
    relay = ViserRelay(dashboard.port, sessions) if dashboard is not None else None
    app = create_app(service, auth, relay, allowed_hosts=hosts,
                     heartbeat=(client.beat, beat_period_s(deadman_s)))
    wp = WebProcess(app, service, client, dashboard, owner, foxglove=bridge)
    service.health_extras = lambda: {
        "controller_restarts": wp.restarts,
        "dashboard_plot_updates": dashboard.refreshes if dashboard is not None else None,
        "dashboard_status_refreshes": dashboard.status_refreshes if dashboard is not None else None,
        "foxglove_url": bridge.url if bridge is not None else None,
    }
    wp.supervise()
    return wp
