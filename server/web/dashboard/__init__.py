"""The viser dashboard (replacing the thesis's Visual C++ GUI, §2.4): safety bar above five
tabs (Control, Model, Trajectory, Plotting, Valve Test), a Study and a Series tab, a 3D pendulum view.

What every browser sees alike (buttons, status, plots, the 3D view) lives in `server.gui`;
each browser's inputs are its own (`client.gui`, built when it connects: fields.py), so one
browser's typing never shows in another's form, and only the control-lease holder's is applied.

viser listens on 127.0.0.1 on an ephemeral port (never public: it has no authentication); the
FastAPI process relays it (server/web/relay.py). One updater thread refreshes the live plots and the
3D view at REFRESH_HZ while the rig is busy (a run, a valve or leak test, a rig check) and at
IDLE_REFRESH_HZ while it rests, by assigning whole `plot.data` tuples inside `server.atomic()`
(queued updates of one property replace each other, so slow browsers do not accumulate a
backlog), and the status, run history and configuration mirror at STATUS_HZ.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import viser

from server.web import viser_wakeup
from server.web.auth import Principal
from server.web.dashboard.calibration_panel import CalibrationPanel
from server.web.dashboard.context import DashboardContext
from server.web.dashboard.control_tab import ControlTab
from server.web.dashboard.fields import Form
from server.web.dashboard.model_tab import ModelTab
from server.web.dashboard.plotting_tab import HISTORY_RUNS, PlottingTab
from server.web.dashboard.safety_bar import SafetyBar
from server.web.dashboard.scene3d import PendulumScene
from server.web.dashboard.series_tab import SeriesTab
from server.web.dashboard.study_tab import StudyTab
from server.web.dashboard.trajectory_tab import TrajectoryTab
from server.web.dashboard.valve_tab import ValveTestTab
from server.web.lab_service import LabService
from server.web.relay import ViserSessions, claim_nonce

log = logging.getLogger("ppam.dashboard")
REFRESH_HZ = 25.0
# Resting, the plots show sensor noise and a hanging pendulum: 10 Hz keeps them live and costs an
# open browser tab less than half what 25 Hz did (each update redraws every plot).
IDLE_REFRESH_HZ = 10.0
STATUS_HZ = 2.0


class Dashboard:
    def __init__(self, service: LabService, sessions: ViserSessions | None = None,
                 still_valid: Callable[[Principal], bool] | None = None,
                 logout: Callable[[Principal], None] | None = None):
        self.sessions = sessions or ViserSessions()
        viser_wakeup.install()  # before the server creates its message buffers
        # viser prints its own (private, loopback) address; nobody should open that one.
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.server.gui.configure_theme(show_share_button=False, control_width="large", show_logo=False,
                                        titlebar_content=None)
        self.ctx = DashboardContext(self.server, service, self.sessions, still_valid)
        self.form = Form(self.ctx)
        gui = self.server.gui
        self.safety = SafetyBar(self.ctx, self.form, logout)
        tabs = gui.add_tab_group()
        self.control = ControlTab(self.ctx, self.form, tabs.add_tab("Control"))
        self.model = ModelTab(self.ctx, self.form, tabs.add_tab("Model"))
        self.trajectory = TrajectoryTab(self.ctx, self.form, tabs.add_tab("Trajectory"))
        self.plotting = PlottingTab(self.ctx, self.form, tabs.add_tab("Plotting"))
        valve_tab = tabs.add_tab("Valve Test")
        self.valves = ValveTestTab(self.ctx, self.form, valve_tab)
        self.calibration = CalibrationPanel(self.ctx, self.form, valve_tab)
        self.study = StudyTab(self.ctx, self.form, tabs.add_tab("Study"))
        self.series = SeriesTab(self.ctx, self.form, tabs.add_tab("Series"))
        self.scene = PendulumScene(self.server, service.config)
        self.ctx.config_listeners.append(self._mirror_views)
        # viser's infra-level hooks (private attribute, pinned viser version): see _connected
        self.server._websock_server.on_client_connect(self._connected)
        self.server._websock_server.on_client_disconnect(self._disconnected)
        # the public hooks (after the browser's first message): each browser's own form
        self.server.on_client_connect(self._build_view)
        self.server.on_client_disconnect(self._drop_view)
        self._stop = threading.Event()
        # set while a browser has a view: with none, the updater sleeps on it (an API-only service
        # would otherwise wake it 12 times a second and ask the rig process for its health twice)
        self._viewers = threading.Event()
        self._config_seen = service.config
        self._last_state: tuple[Any, Any] = (None, None)
        self._busy = False  # the rig's activity (run, procedure) as of the last status refresh
        self.refreshes = 0
        self.status_refreshes = 0  # GET /api/health shows it: how a test knows the browsers were refreshed since
        self._thread = threading.Thread(target=self._updater, name="ppam-dashboard", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self.server.get_port()

    async def _connected(self, conn: Any) -> None:
        """At the websocket handshake (viser's own on_client_connect waits for the first camera
        message, too late for the relay, which waits for this claim before it answers the browser)."""
        live = self.server._websock_server._live_connections.get(conn.client_id)
        request = getattr(live, "request", None)
        if self.sessions.bind(conn.client_id, claim_nonce(getattr(request, "path", None))) is None:
            # Not through the relay (someone on this machine found the loopback port): no access.
            log.warning("viser client %s did not come through the relay: closing it", conn.client_id)
            if live is not None:
                asyncio.get_running_loop().create_task(live.close(1008, "open the dashboard through PPAM Lab"))

    def _disconnected(self, conn: Any) -> None:
        self.sessions.forget(conn.client_id)

    def _build_view(self, client: viser.ClientHandle) -> None:
        view = self.form.build(client)
        self.ctx.views[client.client_id] = view
        self.safety.refresh_views()
        self.safety.offer_take_over(view)
        # the parts computed with numba's kernels (~1 s of CPU the first time) off this callback:
        # the browser's form and status are not held up behind them
        threading.Thread(target=self.ctx.show_deferred, name="ppam-deferred", daemon=True).start()
        self._viewers.set()

    def _drop_view(self, client: viser.ClientHandle) -> None:
        view = self.ctx.views.pop(client.client_id, None)
        if view is not None:
            view.close()

    def _mirror_views(self) -> None:
        cfg = self.ctx.service.config
        for view in list(self.ctx.views.values()):
            view.mirror(cfg)

    def _updater(self) -> None:
        next_t = next_status = time.monotonic()
        while not self._stop.is_set():
            if not self.ctx.views:
                self._viewers.clear()
                if not self.ctx.views:  # looked at again after the clear: a view built between the two sets it
                    self._viewers.wait()
                    next_t = next_status = time.monotonic()  # the first browser gets the state at once
                    continue
            try:
                self._refresh_live()
                if time.monotonic() >= next_status:
                    next_status = time.monotonic() + 1.0 / STATUS_HZ
                    self._refresh_status()
            except Exception:  # noqa: BLE001 - keep the dashboard alive whatever one refresh did
                log.exception("dashboard refresh failed")
            period = 1.0 / (REFRESH_HZ if self._busy else IDLE_REFRESH_HZ)
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))
            next_t = max(next_t, time.monotonic() - period)

    def _refresh_live(self) -> None:
        if not self.server.get_clients():
            return  # nobody to draw for (an API-only service): the first browser gets the state at once
        if self.plotting.update_live():
            self.refreshes += 1
        latest = self.ctx.service.hub.latest
        if latest is not None:
            self.scene.update(float(latest.get("theta_deg", 0.0)), float(latest.get("p1_bar", 0.0)),
                              float(latest.get("p2_bar", 0.0)))

    def _refresh_status(self) -> None:
        health = self.ctx.service.health()
        self.safety.refresh(health)
        ctl = health.get("controller", {})
        self._busy = ctl.get("activity") is not None
        state = (ctl.get("state"), ctl.get("run_id"))
        if state != self._last_state or not self.plotting.settled(ctl.get("run_id")):
            self._last_state = state
            runs = self.ctx.service.list_runs(HISTORY_RUNS)  # one read for both pickers
            self.plotting.refresh_history(runs)
            self.model.identify.refresh_runs(runs)
            if ctl.get("run_id") is None:
                self.control.run_status.content = "No run active."
            else:
                self.control.run_status.content = f"Run **{ctl['run_id']}** is {ctl.get('state')}."
        self.series.refresh()
        cfg = self.ctx.service.config
        if cfg is not self._config_seen:  # changed by the REST API or another browser
            self._config_seen = cfg
            self.ctx.config_changed()
        self.status_refreshes += 1

    def stop(self) -> None:
        self._stop.set()
        self._viewers.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
