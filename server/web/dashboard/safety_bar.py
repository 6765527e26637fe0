"""Always visible above the tabs: reset, the rig's state in one line, a red banner while the
interlock is tripped (cause and time, until Reset), and who has control: each browser's own
line with Take control and Log out. The emergency stop is not a viser button: it is fixed on the
page itself (server/web/estop_button.py), so it never scrolls away and no websocket round trip
through this process stands between a click and the rig."""

from __future__ import annotations

import html
import time
from collections.abc import Callable
from typing import Any

from server.web.auth import Principal
from server.web.dashboard.context import DashboardContext
from server.web.dashboard.fields import Form, FormView

BANNER_STYLE = ("background:#c62828;color:#fff;padding:10px 12px;border-radius:6px;font-weight:600;"
                "font-size:0.95rem;line-height:1.35")


def trip_text(trip: dict) -> str:
    """The cause of a trip in words: its reason and what the interlock recorded."""
    detail = {k: v for k, v in (trip.get("detail") or {}).items() if v is not None}
    source = detail.pop("source", None)
    parts = [str(trip.get("reason", "?")).replace("_", " ")]
    if source:
        parts.append(f"by {source}")
    for k, v in detail.items():
        shown = f"{v:.3g}" if isinstance(v, float) else str(v)
        parts.append(f"{k.replace('_', ' ')} {shown}")
    return ", ".join(parts)


def trip_banner_html(trip: dict) -> str:
    wall = trip.get("wall_time_s")
    when = time.strftime("%Y-%m-%d %H:%M:%S %Z", time.localtime(time.time() if wall is None else float(wall)))
    return (f'<div role="alert" style="{BANNER_STYLE}">TRIPPED: {html.escape(trip_text(trip))}<br>'
            f'<span style="font-weight:400">at {html.escape(when)}. The rig is in the safe state (inlets closed, '
            f'exhausts open); press Reset once the cause is gone.</span></div>')


class SafetyBar:
    def __init__(self, ctx: DashboardContext, form: Form, logout: Callable[[Principal], None] | None = None):
        self.ctx = ctx
        self._logout_session = logout
        gui = ctx.server.gui
        self.banner = gui.add_html("", visible=False)
        form.button("reset", "Reset", self._reset, color="gray", hint="unlatch the e-stop/interlock once its cause is gone")
        self.status = gui.add_markdown("Connecting to the controller...")
        form.local("lease_line", lambda g, o: g.add_markdown("", order=o), leased=False)
        # each browser's own: disabled in the one that has control (nothing to take there)
        form.local("take_control", lambda g, o: g.add_button(
            "Take control", order=o, hint="become the operator: your form is applied, the previous holder's "
            "becomes read-only (asks first if someone has control)"), leased=False)
        form.on_build.append(lambda view: view.handle("take_control").on_click(self._take))
        self.logout = gui.add_button("Log out", color="gray", hint="release control and end this login session")
        self.logout.on_click(self._logout)
        self._last = ""
        self._last_banner = ""

    # -- actions ------------------------------------------------------------------------------------
    def _reset(self, event: Any) -> None:
        def do(who: Any) -> None:
            self.ctx.service.reset(who)
            self.ctx.notify(event.client, "Reset", "Interlock reset: the rig is idle.", "green", 4.0)

        self.ctx.act(event, "Reset", do)

    def _take(self, event: Any) -> None:
        def do(who: Principal) -> None:
            st = self.ctx.service.lease.state()
            if st.holder_id is None or st.holder_id == who.id:
                self._take_over(event, who)
                return
            self._ask_take_over(event.client, "Take control?",
                                f"**{st.holder}** has control (for another {st.remaining_s:.0f} s of "
                                "inactivity). Taking over makes their form read-only and tells them.",
                                "Yes, take control", "Cancel")

        self.ctx.act(event, "Take control", do)

    def _ask_take_over(self, client: Any, title: str, text: str, yes_label: str, no_label: str) -> None:
        with client.gui.add_modal(title) as modal:
            client.gui.add_markdown(text)
            yes = client.gui.add_button(yes_label, color="red")
            no = client.gui.add_button(no_label)

        def confirmed(e: Any) -> None:
            modal.close()
            self.ctx.act(e, "Take control", lambda w: self._take_over(e, w))

        yes.on_click(confirmed)
        no.on_click(lambda _e: modal.close())

    def offer_take_over(self, view: FormView) -> None:
        """A login under the name of whoever has control, in another browser (a new tab, another
        machine): the same person, asked whether to move control here rather than made an observer
        of themselves."""
        who, st = view.who(), self.ctx.service.lease.state()
        if who is None or st.holder_id in (None, who.id) or st.holder != who.name:
            return
        self._ask_take_over(view.client, "You have control in another browser",
                            f"**{who.name}** has control in another browser (another login). Take the session "
                            "over here? That browser's form becomes read-only and is told.",
                            "Take over here", "Only watch here")

    def _take_over(self, event: Any, who: Principal) -> None:
        before = self.ctx.service.take_lease(who, force=True)
        self.refresh_views()
        if before.holder_id is not None and before.holder_id != who.id:
            at = time.strftime("%H:%M:%S")
            for view in list(self.ctx.views.values()):
                other = view.who()
                if other is not None and other.id == before.holder_id:
                    self.ctx.notify(view.client, "Control taken over",
                                    f"{who.name} took control at {at}; your form is read-only now.", "orange", None)
        self.ctx.notify(event.client, "Take control", "You have control.", "green", 4.0)

    def _logout(self, event: Any) -> None:
        def do(who: Principal) -> None:
            self.ctx.service.logout(who)  # hands the lease back, audited
            if self._logout_session is not None:
                self._logout_session(who)
            self.refresh_views()
            client = event.client
            with client.gui.add_modal("Logged out"):
                client.gui.add_html('<p>You are logged out and no longer hold control.</p>'
                                    '<p><a href="/login">Log in again</a></p>')

        self.ctx.act(event, "Log out", do)

    # -- views ---------------------------------------------------------------------------------------
    def refresh(self, health: dict) -> None:
        ctl = health.get("controller", {})
        state = ctl.get("state", "unreachable")
        parts = [f"**State:** {state}"]
        if ctl.get("run_id") is not None:
            parts.append(f"run {ctl['run_id']}")
        trip = ctl.get("trip")
        if state == "tripped" and trip:
            parts.append(f"trip: {trip.get('reason')}")
        activity = health.get("web_activity")
        if activity:
            parts.append(f"{activity['what']} running ({activity['who']})")
        parts.append(f"backend {health.get('backend')}")
        lease = health.get("lease", {})
        parts.append(f"operator **{lease['holder']}**" if lease.get("holder") else "no operator")
        text = " · ".join(parts)
        if text != self._last:
            self._last = text
            self.status.content = text
        banner = trip_banner_html(trip) if state == "tripped" and trip else ""
        if banner != self._last_banner:
            self._last_banner = banner
            with self.ctx.server.atomic():
                if banner:
                    self.banner.content = banner
                self.banner.visible = bool(banner)
        self.refresh_views()

    def refresh_views(self) -> None:
        """Each browser: read-only unless it may edit, and its own line saying who has control."""
        st = self.ctx.service.lease.state()
        for view in list(self.ctx.views.values()):
            self._refresh_view(view, st)

    def _refresh_view(self, view: FormView, st: Any) -> None:
        who = view.who()
        note = ""
        if who is None:
            line, read_only = "**Logged out**: reload the page to log in again.", True
            note = "Logged out: reload the page to log in again."
        elif st.holder_id == who.id:
            line, read_only = f"**{who.name}**, you have control: your form is applied.", False
        elif st.holder_id is None:
            line, read_only = f"**{who.name}**: nobody has control; your first change takes it.", False
        else:
            where = " in another browser" if st.holder == who.name else ""
            line, read_only = (f"**{who.name}**, you are an observer: **{st.holder}** has control{where}. "
                               "Your form follows theirs (read-only)."), True
            note = f"**{st.holder}** has control{where} — press **Take control** (top of the panel) to use these."
        handle = view.handle("lease_line")
        if handle.content != line:
            handle.content = line
        take = view.handle("take_control")
        holding = who is not None and st.holder_id == who.id
        if take.disabled != holding:
            take.disabled = holding
        view.set_read_only(read_only, note)
