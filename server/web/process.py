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

from fastapi import FastAPI

from hardware.owner_lock import OwnerLock
from ppam_core.truth import PlantTruth
from server.control.errors import Refused, RigUnavailable
from server.control.rig_client import RigClient
from server.datadir import StartRefused, claim_data_dir
from server.runs.storage import DB_FILE, StorageError, check_database, damaged_message
from server.web.app import create_app
from server.web.auth import Authenticator, OperatorToken
from server.web.dashboard import Dashboard
from server.web.host_check import AllowedHosts
from server.web.lab_service import LabService
from server.web.relay import ViserRelay, ViserSessions
from server.web.telemetry_hub import TelemetryHub, max_viewers_from_env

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

    def close(self) -> None:
        if self._stop is not None:
            self._stop.set()
        if self.dashboard is not None:
            self.dashboard.stop()
        self.client.shutdown()
        self.service.close()
        if self.owner is not None:
            self.owner.release()


def build_web_process(data_dir: Path, backend: str, token: OperatorToken, with_dashboard: bool = True,
                      seed: int = 0, owner: OwnerLock | None = None, bind_host: str = "127.0.0.1",
                      truth: PlantTruth | None = None) -> WebProcess:
    """Refuses (StartRefused) before anything runs when the data directory is in use or its
    config.toml does not validate, and when the controller cannot start on it (damaged runs.sqlite).
    `owner`: the directory's lock if the caller took it already; this process owns the directory,
    its rig processes work under it. `truth`: the simulated rig's hidden plant model."""
    owner = owner or claim_data_dir(data_dir)
    try:
        client = RigClient(backend=backend, data_dir=data_dir, seed=seed, claim=False, truth=truth)
        hub = TelemetryHub(max_viewers=max_viewers_from_env())
        service = LabService(data_dir, client, backend, hub, refused=(Refused,), unavailable=(RigUnavailable,),
                             storage_failed=(StorageError,))
        db = data_dir / DB_FILE
        problems = check_database(db)  # before a controller is spawned (it checks again, for itself)
        if problems:
            raise StartRefused(damaged_message(db, problems))
        client.start()
    except BaseException:
        owner.release()
        raise
    client.add_listener(hub.publish)
    sessions = ViserSessions()
    auth = Authenticator(token)
    dashboard = (Dashboard(service, sessions, still_valid=auth.still_valid,
                           logout=lambda who: auth.sessions.revoke_principal(who.id))
                 if with_dashboard else None)
    relay = ViserRelay(dashboard.port, sessions) if dashboard is not None else None
    app = create_app(service, auth, relay, allowed_hosts=AllowedHosts.from_env(bind_host))
    wp = WebProcess(app, service, client, dashboard, owner)
    service.health_extras = lambda: {
        "controller_restarts": wp.restarts,
        "dashboard_plot_updates": dashboard.refreshes if dashboard is not None else None,
    }
    wp.supervise()
    return wp
