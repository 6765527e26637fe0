"""What every dashboard tab needs: the viser server, the lab service, who a browser is, and
one way to run an operator action so that any refusal becomes a notification in that browser."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import viser

from server.web.auth import Principal
from server.web.lab_service import Conflict, Invalid, LabService, NotFound, Unavailable
from server.web.lease import LeaseHeld
from server.web.relay import ViserSessions

log = logging.getLogger("ppam.dashboard")
# Every uPlot chart's padding (top, right, bottom, left; px): room above the plot for the top
# tick's label, which uPlot's own padding leaves cut at the canvas's edge.
PLOT_PADDING = (12, 8, 0, 0)


def add_plot(gui: Any, data: Any, series: Any, **options: Any) -> Any:
    """A uPlot chart of the dashboard: viser's `add_uplot` with the dashboard's padding."""
    return gui.add_uplot(data, series, padding=PLOT_PADDING, **options)


class Deferred:
    """A part of the dashboard computed with numba's kernels, which cost the web process ~1 s of
    CPU to load: brought up to date only while a browser is connected, so that a service no
    browser opens (API-only, scripted) never loads them; the first browser to connect brings
    every stale one up to date (`DashboardContext.show_deferred`)."""

    def __init__(self, server: viser.ViserServer, show: Callable[[], None]):
        self._server, self._show, self._stale = server, show, True

    def invalidate(self) -> None:
        self._stale = True
        if self._server.get_clients():
            self.show()

    def show(self) -> None:
        if self._stale:
            self._stale = False
            self._show()


@dataclass
class DashboardContext:
    server: viser.ViserServer
    service: LabService
    sessions: ViserSessions
    # still_valid(principal): False once its session logged out (None: sessions never end)
    still_valid: Callable[[Principal], bool] | None = None
    # callbacks run after the configuration changed (from the UI or the REST API)
    config_listeners: list[Callable[[], None]] = field(default_factory=list)
    # each connected browser's own inputs (server.web.dashboard.fields.FormView), by viser client id
    views: dict[int, Any] = field(default_factory=dict)
    deferred: list[Deferred] = field(default_factory=list)
    _busy: set[str] = field(default_factory=set)
    _busy_lock: threading.Lock = field(default_factory=threading.Lock)

    def defer(self, show: Callable[[], None]) -> Deferred:
        """`show` run when a browser first needs it and again after each `invalidate()`, never
        before a browser connects; its `invalidate` also goes on the config listeners."""
        part = Deferred(self.server, show)
        self.deferred.append(part)
        self.config_listeners.append(part.invalidate)
        return part

    def show_deferred(self) -> None:
        for part in self.deferred:
            part.show()

    def who(self, event: Any) -> Principal | None:
        return None if event.client_id is None else self.principal(event.client_id)

    def principal(self, client_id: int) -> Principal | None:
        """Whose browser this viser client is; None if unknown or logged out since."""
        who = self.sessions.principal_of(client_id)
        if who is not None and self.still_valid is not None and not self.still_valid(who):
            return None
        return who

    def view(self, client: Any) -> Any:
        """The browser's own inputs (FormView); None for a browser still connecting."""
        return None if client is None else self.views.get(client.client_id)

    @staticmethod
    def notify(client: Any, title: str, body: str, color: str = "blue", seconds: float | None = 6.0) -> None:
        if client is not None:
            client.add_notification(title, body, color=color, auto_close_seconds=seconds, with_close_button=True)

    def act(self, event: Any, title: str, fn: Callable[[Principal], Any], once: str | None = None,
            on_refused: Callable[[str], None] | None = None) -> Any:
        """Run `fn(principal)` for the browser behind `event`; refusals become a red notification
        naming what to fix (and `on_refused(reason)`), and nothing else happens.
        `once`: refuse a second concurrent press."""
        client = event.client
        who = self.who(event)
        if who is None:
            self.notify(client, title, "This browser is not logged in: reload the page and log in.", "red")
            if on_refused is not None:
                on_refused("not logged in")
            return None
        if once is not None:
            with self._busy_lock:
                if once in self._busy:
                    self.notify(client, title, "Already in progress.", "yellow", 3.0)
                    return None
                self._busy.add(once)
        try:
            return fn(who)
        except Invalid as exc:
            self.notify(client, f"{title}: invalid input", "\n".join(exc.problems), "red", 15.0)
            if on_refused is not None:
                on_refused("; ".join(exc.problems))
        except LeaseHeld as exc:  # in words, with the dashboard's own way to take over
            reason = f"{exc.holder} has control — press Take control (top of the panel) to take over"
            self.notify(client, f"{title}: refused", reason + ".", "red", 10.0)
            if on_refused is not None:
                on_refused(reason)
        except (Conflict, NotFound, Unavailable) as exc:
            self.notify(client, f"{title}: refused", str(exc), "red", 10.0)
            if on_refused is not None:
                on_refused(str(exc))
        except Exception as exc:  # noqa: BLE001 - a dashboard callback must not die silently
            log.exception("%s failed", title)
            self.notify(client, f"{title}: failed", f"{type(exc).__name__}: {exc}", "red", 15.0)
            if on_refused is not None:
                on_refused(f"{type(exc).__name__}: {exc}")
        finally:
            if once is not None:
                with self._busy_lock:
                    self._busy.discard(once)
        return None

    def config_changed(self) -> None:
        for fn in list(self.config_listeners):
            try:
                fn()
            except Exception:  # noqa: BLE001
                log.exception("config listener failed")
