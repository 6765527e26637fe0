"""Dashboard pieces that need no browser: config field metadata, the study plot data, the
telemetry hub window, the lease, operator names and sessions, the trip banner text, token
handling and bind refusal, the relay's matching of viser clients to logins, a dashboard that no
browser watches."""

from __future__ import annotations

import asyncio
import os
import stat
import threading
import time

import numpy as np
import pytest

from hardware.factory import make_rig
from ppam_core.records import COLUMNS, SIGNAL_COLUMNS
from ppam_core.studies.sweep import FrequencySweep, SweepResult, SweepRow
from server.control.errors import Refused
from server.control.rig_service import RigService
from server.datadir import StartRefused
from server.runs.channels import channel_values
from server.web import dashboard as dashboard_package
from server.web.auth import (
    Authenticator,
    OperatorToken,
    Principal,
    SessionStore,
    check_bind,
    operator_name,
    resolve_token,
)
from server.web.dashboard import Dashboard
from server.web.dashboard.fields import NotANumber, field_info, nest, parse_number
from server.web.dashboard.identify_panel import parse_run_ids
from server.web.dashboard.safety_bar import trip_banner_html, trip_text
from server.web.dashboard.series_tab import series_plot_data, series_y_range
from server.web.dashboard.study_tab import curves, parse_frequencies
from server.web.dashboard.valve_tab import leak_markdown
from server.web.lab_service import Invalid, LabService
from server.web.lease import ControlLease, LeaseHeld
from server.web.relay import CLAIM_PARAM, ViserSessions, claim_nonce, claim_or_close
from server.web.telemetry_hub import WINDOW_CHANNELS, WINDOW_S, TelemetryHub


def test_field_info_reads_schema_ranges() -> None:
    desc, lo, hi = field_info("trajectory.frequency_hz")
    assert (lo, hi) == (0.1, 4.0) and "Hz" in desc
    assert nest("a.b.c", 1) == {"a": {"b": {"c": 1}}}


def test_study_curves_mark_the_calculated_ps() -> None:
    rows = [SweepRow(ps_nm=ps, air_in_mg=0, air_out_mg=0, exergy_in_j=e, exergy_out_j=0, valve_in_ms=0, valve_out_ms=0,
                     valve_total_ms=v, rms_error_deg=0, pressure_clamped_fraction=0)
            for ps, e, v in ((10, 5.0, 30), (20, 3.0, 20), (30, 4.0, 25))]
    res = SweepResult([FrequencySweep(2.0, 17.5, 20.0, 20.0, (20.0, 20.0), rows)], 3.0)
    (x, curve, marker), marks = curves(res, "exergy_in_j")
    assert marks == [17.5] and np.all(np.diff(x) >= 0) and np.isfinite(curve).all()
    at = np.flatnonzero(x == 17.5)
    assert list(marker[at]) == [3.5, 0.0, 5.0, 3.5]  # on the curve, a vertical line from 0 to the top
    assert curve[at[0]] == pytest.approx(3.5)


def test_parse_frequencies_names_the_range() -> None:
    assert parse_frequencies("1.5, 2") == [1.5, 2.0]
    with pytest.raises(Invalid, match=r"\[0.1, 4\]"):
        parse_frequencies("9")
    with pytest.raises(Invalid):
        parse_frequencies("a,b")


def test_identify_run_list_is_1_to_20_ids_named_by_its_field() -> None:
    assert parse_run_ids("3, 4;5") == [3, 4, 5]
    with pytest.raises(Invalid, match=r"Runs to fit = 'x'"):
        parse_run_ids("x")
    with pytest.raises(Invalid, match=r"Runs to fit: give 1 to 20"):
        parse_run_ids(" ")
    with pytest.raises(Invalid, match=r"Runs to fit: give 1 to 20"):
        parse_run_ids(",".join(map(str, range(21))))


def test_hub_window_follows_the_current_run() -> None:
    hub = TelemetryHub()
    for k in range(5):
        hub.publish({"kind": "telemetry", "run_id": 1, "t_s": k * 0.02, "theta_deg": k, "signals": [1, 0, 0, 0, 0, 0, 1, 1]})
    run_id, w = hub.window()
    assert run_id == 1 and w.shape[0] == 5 and w[-1, 2] == 4
    hub.publish({"kind": "telemetry", "run_id": None, "t_s": 9.0, "theta_deg": 1.0})  # idle: not in the window
    hub.publish({"kind": "telemetry", "run_id": 2, "t_s": 0.0, "theta_deg": 0.0})
    run_id, w = hub.window()
    assert run_id == 2 and w.shape[0] == 1


def test_valve_channels_count_valves_so_an_open_exhaust_signal_is_two_valves() -> None:
    """SPEC §5: each muscle has 2 inlet valves on 2 signals and 4 exhaust valves on 2 signals
    (an exhaust signal drives a pair). The live window, the viewers' messages and a stored
    run's channels all count valves: inlets 0-2, exhausts 0, 2 or 4, as the studies do."""
    signals = [1, 0, 1, 1, 0, 0, 1, 0]  # m1: one inlet, both exhaust pairs; m2: one exhaust pair
    hub = TelemetryHub()
    seen: list[dict] = []
    hub.add_listener(seen.append)
    hub.publish({"kind": "telemetry", "run_id": 1, "t_s": 0.0, "signals": signals})
    _, w = hub.window()
    by_name = dict(zip(WINDOW_CHANNELS, w[0], strict=True))
    expected = {"m1_inlets": 1.0, "m1_exhausts": 4.0, "m2_inlets": 0.0, "m2_exhausts": 2.0}
    assert {k: by_name[k] for k in expected} == expected
    assert {k: seen[0][k] for k in expected} == expected  # what /ws/telemetry sends
    rows = np.zeros((1, len(COLUMNS)))
    rows[0, SIGNAL_COLUMNS] = signals
    assert {k: float(channel_values(rows, k)[0]) for k in expected} == expected


def test_lease_one_holder_until_idle_or_forced() -> None:
    now = [0.0]
    lease = ControlLease(ttl_s=10.0, clock=lambda: now[0])
    lease.require("a")
    with pytest.raises(LeaseHeld, match="observer"):
        lease.require("b")
    now[0] = 11.0
    lease.require("b")  # lapsed
    assert lease.acquire("a", force=True) and lease.state().holder == "a"
    assert not lease.release("b") and lease.release("a")


def test_two_sessions_of_one_name_are_two_lease_holders_shown_by_name() -> None:
    lease = ControlLease(ttl_s=10.0, clock=lambda: 0.0)
    lease.require("session-1", "Ada")
    st = lease.state()
    assert (st.holder, st.holder_id) == ("Ada", "session-1")
    with pytest.raises(LeaseHeld, match="held by Ada"):
        lease.require("session-2", "Ada")


def test_operator_names_are_checked_and_sessions_remember_them() -> None:
    assert operator_name("  Ada   Lovelace ") == "Ada Lovelace"
    assert operator_name("O'Neil-2.b_x") == "O'Neil-2.b_x"
    for bad in ("", "   ", "<b>x</b>", "-dash first", "x" * 41, "a\nb;c"):
        assert operator_name(bad) is None, bad
    auth = Authenticator(OperatorToken("t" * 20, "env"), SessionStore())
    sid = auth.sessions.create("Ada")
    who = auth.principal({}, {"ppam_session": sid})
    assert who is not None and who.name == "Ada" and who.id.startswith("session-") and auth.still_valid(who)
    assert auth.sessions.revoke_principal(who.id) == 1
    assert not auth.still_valid(who) and auth.principal({}, {"ppam_session": sid}) is None


def test_the_trip_banner_names_cause_source_and_time() -> None:
    trip = {"reason": "overpressure", "detail": {"p1_bar_abs": 4.6123, "limit_bar_abs": 4.5}, "wall_time_s": 0.0}
    assert trip_text(trip) == "overpressure, p1 bar abs 4.61, limit bar abs 4.5"
    assert trip_text({"reason": "estop", "detail": {"source": "Ada"}}) == "estop, by Ada"
    html = trip_banner_html({"reason": "estop", "detail": {"source": "<script>"}, "wall_time_s": 0.0})
    assert 'role="alert"' in html and "&lt;script&gt;" in html and "<script>" not in html
    assert "1970-01-01" in html or "1969-12-31" in html  # the trip's own time, not now


def test_token_generated_private_and_reused(tmp_path) -> None:
    t = resolve_token(tmp_path, environ={})
    assert t.source == "generated" and len(t.value) >= 16
    assert stat.S_IMODE(os.stat(tmp_path / "token").st_mode) == 0o600
    again = resolve_token(tmp_path, environ={})
    assert again.value == t.value and again.source == "file"
    assert resolve_token(tmp_path, environ={"PPAM_TOKEN": "x" * 20}).source == "env"
    with pytest.raises(ValueError):
        resolve_token(tmp_path, environ={"PPAM_TOKEN": "short"})


def test_non_loopback_bind_needs_an_explicit_token() -> None:
    check_bind("127.0.0.1", OperatorToken("x" * 20, "generated"))
    check_bind("0.0.0.0", OperatorToken("x" * 20, "env"))
    with pytest.raises(StartRefused, match="PPAM_TOKEN"):
        check_bind("0.0.0.0", OperatorToken("x" * 20, "generated"))


def test_the_3d_view_follows_the_pendulum_but_not_the_sensor_noise_of_a_resting_rig() -> None:
    import viser

    from ppam_core.config import load_config
    from server.web.dashboard.scene3d import PendulumScene

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = PendulumScene(server, load_config())
        scene.update(5.0, 1.12, 1.53)
        assert scene.angle_label.text.startswith("+5.0 deg")
        for noisy in ((5.09, 1.13, 1.52), (4.92, 1.11, 1.54)):  # an encoder count, a pressure count
            scene.update(*noisy)
            assert scene.angle_label.text == "+5.0 deg  p1 1.12  p2 1.53 bar gauge"
        scene.update(5.3, 1.12, 1.53)  # the pendulum moved
        assert scene.angle_label.text.startswith("+5.3 deg")
        scene.update(5.3, 1.20, 1.53)  # a muscle filled
        assert "p1 1.20" in scene.angle_label.text
    finally:
        server.stop()


def test_the_3d_view_lights_the_pendulum_without_shadow_maps() -> None:
    import viser
    from viser._messages import EnableLightsMessage

    from ppam_core.config import load_config
    from server.web.dashboard.scene3d import PendulumScene

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        PendulumScene(server, load_config())
        buffer = server._websock_server.get_message_buffer()  # what every browser that connects is sent
        lights = [m for m in buffer.message_from_id.values() if isinstance(m, EnableLightsMessage)]
        assert [(m.enabled, m.cast_shadow) for m in lights] == [(True, False)]
    finally:
        server.stop()


def test_a_deferred_part_is_computed_once_a_browser_needs_it_and_again_only_after_a_change() -> None:
    import viser

    from server.web.dashboard.context import DashboardContext

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        ctx = DashboardContext(server, service=None, sessions=None)  # type: ignore[arg-type]
        shown: list[int] = []
        ctx.defer(lambda: shown.append(len(shown)))
        for listener in ctx.config_listeners:  # a configuration change with no browser connected
            listener()
        assert shown == []
        ctx.show_deferred()  # the first browser connects
        ctx.show_deferred()  # a second one: nothing changed since
        assert shown == [0]
        for listener in ctx.config_listeners:
            listener()
        ctx.show_deferred()
        assert shown == [0, 1]
    finally:
        server.stop()


def test_a_value_typed_in_a_browser_survives_a_config_echo_that_comes_before_its_callback() -> None:
    """viser stores a browser's value at once but runs its callback later, in a thread pool. A
    configuration change mirrored into the form in between must not overwrite the typing (on a
    loaded host the typed 9 Hz was replaced by the applied 1.5 Hz, then "applied" without a word)."""
    import viser
    from viser._messages import GuiUpdateMessage

    from ppam_core.config import load_config
    from server.web.dashboard.fields import BoundField, Slot, number_text

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        key = "trajectory.frequency_hz"
        cfg = load_config()
        handle = server.gui.add_text("Frequency (Hz)", number_text(cfg.trajectory.frequency_hz))
        slot = Slot(key, "Frequency (Hz)", "root", 0.0, lambda gui, order: handle, key=key, numeric=True)
        field = BoundField(None, slot, handle, None)  # type: ignore[arg-type] - mirror needs no view
        typed = number_text(cfg.trajectory.frequency_hz + 1.0)
        # the browser's message, handled as viser handles it; no browser of that id, so no callback yet
        asyncio.run(server.gui._handle_gui_updates(4242, GuiUpdateMessage(handle._impl.uuid, {"value": typed})))
        assert handle.value == typed and field.editing()
        other = cfg.model_copy(update={"run": cfg.run.model_copy(update={"duration_s": 3.0})})
        field.mirror(other)  # another input's apply: this one is left alone
        assert handle.value == typed
        field.mirror(other, force=True)  # a refusal reverts it to the applied value
        assert handle.value == number_text(cfg.trajectory.frequency_hz) and not field.editing()
        moved = cfg.model_copy(update={"trajectory": cfg.trajectory.model_copy(update={"frequency_hz": 2.5})})
        field.mirror(moved)  # and it follows the configuration again
        assert handle.value == "2.5"
    finally:
        server.stop()


@pytest.mark.parametrize(("typed", "number"), [("1e3", 1000.0), (" 2 ", 2.0), ("-0.5", -0.5), (".25", 0.25),
                                               ("+3.", 3.0), ("2.5E-1", 0.25)])
def test_a_number_field_reads_its_whole_text(typed: str, number: float) -> None:
    assert parse_number(typed) == number


@pytest.mark.parametrize(("typed", "reason"), [("4e", "not a number: 4e"), ("1.7x", "not a number: 1.7x"),
                                               ("", "empty: type a number"), ("abc", "not a number: abc"),
                                               ("nan", "not a number: nan"), ("inf", "not a number: inf"),
                                               ("1_000", "not a number: 1_000"), ("1e999", "not a finite number: 1e999"),
                                               ("1.2.3", "not a number: 1.2.3"), ("0x10", "not a number: 0x10")])
def test_a_number_field_refuses_any_text_that_is_not_entirely_a_number(typed: str, reason: str) -> None:
    with pytest.raises(NotANumber) as err:
        parse_number(typed)
    assert str(err.value) == reason


def test_each_viser_connection_is_tied_to_its_login_by_its_nonce_in_any_order() -> None:
    ada, bob = Principal("session", "session-a", "Ada"), Principal("session", "session-b", "Bob")
    sessions = ViserSessions()
    claim_ada, claim_bob = sessions.expect(ada), sessions.expect(bob)
    bob_path = f"/?{CLAIM_PARAM}={claim_bob.nonce}"
    assert sessions.bind(8, claim_nonce(bob_path)) == bob  # Bob's connection came first
    assert sessions.bind(7, claim_ada.nonce) == ada
    assert sessions.principal_of(7) == ada and sessions.principal_of(8) == bob
    assert claim_ada.claimed.is_set() and claim_bob.claimed.is_set()


def test_a_connection_without_a_registered_nonce_gets_no_login() -> None:
    ada = Principal("session", "session-a", "Ada")
    sessions = ViserSessions()
    claim = sessions.expect(ada)
    assert sessions.bind(5, None) is None and sessions.bind(6, "guessed") is None  # the loopback port, found
    sessions.cancel(claim)  # the relay gave up on it: its late callback gets nothing
    assert sessions.bind(7, claim.nonce) is None and sessions.principal_of(7) is None
    assert claim_nonce("/") is None and claim_nonce(None) is None


def test_the_relay_waits_for_a_slow_connect_callback_and_stops_when_viser_closes() -> None:
    late = threading.Event()
    threading.Timer(0.3, late.set).start()  # a loaded machine: the callback comes after a delay
    assert asyncio.run(claim_or_close(late, still_open=lambda: True)) is True
    assert asyncio.run(claim_or_close(threading.Event(), still_open=lambda: False)) is False
    assert asyncio.run(claim_or_close(threading.Event(), still_open=lambda: True, hang_s=0.0)) is False


class _WaitSeen(threading.Event):
    """An Event that tells when a thread first waits on it."""

    def __init__(self) -> None:
        super().__init__()
        self.waited = threading.Event()

    def wait(self, timeout: float | None = None) -> bool:
        self.waited.set()
        return super().wait(timeout)


class _DashboardThreading:
    """The dashboard module's `threading`, its Events seen waiting on (the rest is threading's)."""

    Event = _WaitSeen

    def __getattr__(self, name: str):
        return getattr(threading, name)


def test_a_dashboard_no_browser_watches_asks_the_rig_for_nothing(tmp_path, monkeypatch) -> None:
    """An API-only `ppam serve`: the dashboard's updater sleeps until a browser connects (on the
    event a browser's view sets), instead of waking 12 times a second to ask the rig process for
    its health (with a view it asks at once, then at STATUS_HZ; the browser tests cover that path)."""
    svc = RigService(make_rig("sim", None, seed=0), tmp_path / "data").start()
    lab = LabService(svc.data_dir, svc, "sim", refused=(Refused,))
    asked: list[float] = []
    health = lab.health
    lab.health = lambda: asked.append(time.monotonic()) or health()  # type: ignore[method-assign]
    monkeypatch.setattr(dashboard_package, "threading", _DashboardThreading())
    dashboard = Dashboard(lab)
    try:
        # an awake updater would ask at once and then wait on its stop event, never on this one
        assert dashboard._viewers.waited.wait(30.0), "the updater did not go to sleep"
        assert asked == [] and dashboard.refreshes == 0 and not dashboard._stop.waited.is_set()
    finally:
        dashboard.stop()
        svc.shutdown()
    assert not dashboard._thread.is_alive()  # stop() wakes the sleeping updater


def test_a_run_still_recorded_as_running_when_the_rig_goes_idle_is_picked_once_its_record_says_done(tmp_path) -> None:
    """The rig frees itself before it stores how a run ended: the history read at that state
    change lists the run as running and picks the previous one. The dashboard must read it again
    until the record is final (a CI run on a loaded host: both pickers kept the older run)."""
    from server.runs.storage import RunStore

    svc = RigService(make_rig("sim", None, seed=0), tmp_path / "data").start()
    lab = LabService(svc.data_dir, svc, "sim", refused=(Refused,))
    dashboard = Dashboard(lab)
    writer = RunStore.in_dir(svc.data_dir)  # what the rig process's store writer does, step by step
    try:
        older = writer.create_run({}, {}, "sim", status="done")
        newest = writer.create_run({}, {}, "sim", status="running")
        dashboard._refresh_status()  # the rig is idle, the newest run's record not yet final
        assert dashboard.plotting._listing[2].startswith(f"run {older} · experiment · done")
        writer.set_status(newest, "done", {"ticks": 1})
        dashboard._refresh_status()  # the next status tick, no state change since
        assert dashboard.plotting._listing[2].startswith(f"run {newest} · experiment · done")
        assert dashboard.plotting.settled(None)
    finally:
        writer.close()
        dashboard.stop()
        svc.shutdown()


@pytest.mark.parametrize(("summary", "words"), [
    (None, " · experiment"),
    ({"series": {"id": 3, "index": 1, "rest": {}}}, " · series 3 run 2"),
    ({"kind": "valve_test", "valve_test": {"muscle": 1, "signal": "inlet_a"}}, " · valve test m1 inlet_a"),
    ({"kind": "leak_test", "leak_test": {"muscle": None, "fill_bar_abs": 2.5}}, " · leak test both muscles"),
    ({"kind": "leak_test", "leak_test": {"muscle": 2}}, " · leak test m2"),
    ({"kind": "rig_check", "rig_check": {"step": "valve", "signal": "m1_exhaust_a", "checks": []}},
     " · rig check valve m1_exhaust_a"),
    ({"kind": "rig_check", "rig_check": {"step": "channels", "signal": None}}, " · rig check channels"),
    ({"kind": "calibration", "calibration": {"reference_bar_abs": 2.5, "volts": [1.9, 1.9]}},
     " · calibration 2.5 bar abs"),
])
def test_every_kind_of_stored_run_has_a_label_naming_what_made_it(summary, words) -> None:
    from server.web.dashboard.plotting_tab import run_label

    run = {"id": 7, "status": "done", "created": "2026-12-24T18:00:00.123", "summary": summary}
    assert run_label(run) == f"run 7{words} · done · 2026-12-24T18:00:00"


def test_the_live_plots_window_is_the_last_10_s_while_the_hub_keeps_more_for_the_workspace() -> None:
    hub = TelemetryHub()
    for k in range(1000):  # 20 s at 50 Hz: what the ring holds
        hub.publish({"kind": "telemetry", "run_id": 1, "t_s": k * 0.02, "theta_deg": 0.0})
    _, whole = hub.window()
    _, last = hub.window(span_s=WINDOW_S)
    assert whole[0, 0] == 0.0 and whole[-1, 0] == pytest.approx(19.98)
    assert last[-1, 0] == whole[-1, 0] and last[0, 0] >= whole[-1, 0] - WINDOW_S
    assert last[0, 0] - 0.02 < whole[-1, 0] - WINDOW_S  # nothing of the last 10 s left out


def test_the_leak_result_gives_the_pressure_change_over_the_hold_with_its_own_sign() -> None:
    """A muscle whose pressure rose over the hold (the pendulum settled, squeezing it) read
    "ended at 2.50 bar abs (-154 mbar)": the fall's sign, beside the rise it named."""
    result = {"muscle": 1, "pass": True, "pressure_slope_bar_s": -1e-5, "tolerance_bar_s": 0.02, "hold_s": 2.0,
              "fill_bar_abs": 2.5, "muscle1": {"start_bar_abs": 2.346, "end_bar_abs": 2.500}}
    text = leak_markdown(result, volume_m3=367e-6)
    assert "Closed at 2.35 bar abs for 2 s, ended at 2.50 bar abs (+154 mbar)" in text
    result["muscle1"] = {"start_bar_abs": 2.560, "end_bar_abs": 2.480}
    assert "ended at 2.48 bar abs (-80 mbar)" in leak_markdown(result, volume_m3=367e-6)


def test_a_series_plot_shows_the_rigs_measured_points_only_and_the_model_at_its_own() -> None:
    """The rig's 4 runs were drawn as 30 points, read off a line between them at every value of the
    offline sweep: each curve has its own points, NaN (no point, the line joined) elsewhere."""
    curve = {"rows": [{"x": 15.0, "mean": 40.0}, {"x": 20.0, "mean": 30.0}, {"x": 25.0, "mean": None}],
             "offline": {"nominal": [[15.0, 41.0], [17.5, 36.0], [20.0, 31.0]]}}
    x, rig, model = series_plot_data([curve], "nominal")
    assert x.tolist() == [15.0, 17.5, 20.0]
    assert rig[0] == 40.0 and np.isnan(rig[1]) and rig[2] == 30.0
    assert model.tolist() == [41.0, 36.0, 31.0]


def test_the_series_plots_objective_axis_spans_every_finite_value_whatever_curve_starts_with_a_gap() -> None:
    x = np.array([10.0, 15.0, 20.0])
    rig = np.array([np.nan, 4.0, np.nan])  # a tune's one run, at none of the sweep's first values
    model = np.array([6.0, 3.0, 8.0])
    lo, hi = series_y_range((x, rig, model))
    assert lo < 3.0 and hi > 8.0 and hi - lo < 6.0
    assert series_y_range((x, np.full(3, np.nan))) is None
