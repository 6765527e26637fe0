"""The web process of `ppam serve`, put together: the controller process (spawned and kept
alive), the telemetry hub, the lab service, the viser dashboard and the FastAPI app.

A supervisor thread restarts the controller process if it dies (kill -9, crash): the new one
marks the dead one's unfinished runs `aborted` and the service carries on; health shows the
new controller_pid.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path

from fastapi import FastAPI

from server.control.rig_process import Refused, RigClient, RigUnavailable
from server.web.app import create_app
from server.web.auth import Authenticator, OperatorToken
from server.web.dashboard import Dashboard
from server.web.lab_service import LabService
from server.web.relay import ViserRelay, ViserSessions
from server.web.telemetry_hub import TelemetryHub

log = logging.getLogger("ppam.web")
SUPERVISE_S = 0.5


@dataclass
class WebProcess:
    app: FastAPI
    service: LabService
    client: RigClient
    dashboard: Dashboard | None
    restarts: int = 0
    _stop: threading.Event | None = None

    def supervise(self) -> None:
        self._stop = threading.Event()
        threading.Thread(target=self._supervisor, name="ppam-supervisor", daemon=True).start()

    def _supervisor(self) -> None:
        assert self._stop is not None
        while not self._stop.wait(SUPERVISE_S):
            if not self.client.alive():
                log.warning("controller process ended: starting a new one")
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


def build_web_process(data_dir: Path, backend: str, token: OperatorToken, with_dashboard: bool = True,
                      seed: int = 0) -> WebProcess:
    data_dir.mkdir(parents=True, exist_ok=True)
    client = RigClient(backend=backend, data_dir=data_dir, seed=seed).start()
    hub = TelemetryHub()
    client.add_listener(hub.publish)
    service = LabService(data_dir, client, backend, hub, refused=(Refused,), unavailable=(RigUnavailable,))
    sessions = ViserSessions()
    auth = Authenticator(token)
    dashboard = (Dashboard(service, sessions, still_valid=auth.still_valid,
                           logout=lambda who: auth.sessions.revoke_principal(who.id))
                 if with_dashboard else None)
    relay = ViserRelay(dashboard.port, sessions) if dashboard is not None else None
    app = create_app(service, auth, relay)
    wp = WebProcess(app, service, client, dashboard)
    service.health_extras = lambda: {
        "controller_restarts": wp.restarts,
        "dashboard_plot_updates": dashboard.refreshes if dashboard is not None else None,
    }
    wp.supervise()
    return wp
