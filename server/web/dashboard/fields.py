"""GUI inputs bound to configuration keys, one set per browser.

viser's `server.gui` is shared by every browser: an input made there shows one browser's
typing in all of them. So the tabs only *declare* their inputs (`Form.number`, `.checkbox`,
`.dropdown`, `.local`, `.local_number`) and the buttons of controlling actions (`.button`):
where they go (the container open at the declaration) and in which order. When a browser
connects, `Form.build` makes that browser's own handles with `client.gui`, nested in the shared
tabs and folders, as a `FormView`.

Rules:
- Only the control-lease holder's edits are applied. Inputs report every keystroke, so a
  change is checked after a short pause (DEBOUNCE_S): a valid value becomes the
  configuration at once (GET /api/config shows it); a refused one reverts to the applied value,
  with the reason beside the field (and a notification).
- An observer's inputs are disabled and follow the applied configuration live; an edit that
  reaches the server anyway (a race with a take-over) is reverted, never applied. The buttons of
  controlling actions are disabled for them too, each folder's with a line saying who has
  control, and for everyone while their action is not possible (`available`).
- A configuration change mirrored into the forms leaves alone an input that holds typing not yet
  applied, until its own apply or refusal; losing the control lease drops that typing.
- Start reads the holder's inputs again and validates the whole configuration, so no half-typed
  value can start.
- A number is typed as text and read whole (`parse_number`): a text that is not entirely one finite
  number, or is empty, is never applied; the field keeps it, with the reason under it ("not a
  number: 4e"), until it is corrected, and Start (any action reading the field) is refused
  naming it. (viser's number input applies what is left of a text after dropping the letters
  it cannot show: "4e" became 4, "1.7x" 1.7.) What is applied is written back as the field's
  text, so the field always shows the applied number.
Every number's allowed range comes from the pydantic schema (ppam_core/config.py) and is shown
in its hint; inputs carry no min/max (a bound would silently clamp what was typed).
"""

from __future__ import annotations

import contextlib
import math
import re
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel
from viser._gui_api import _apply_default_order  # pinned viser: the order a new element would get

from ppam_core.config import ExperimentConfig, deep_merge, field_choices, field_range, nest
from server.web.auth import Principal
from server.web.dashboard.context import DashboardContext
from server.web.lab_service import Invalid

DEBOUNCE_S = 0.6
MESSAGE_PREFIX = "**Not applied:** "
# one decimal number, optionally signed, with an optional exponent: nothing else (no "nan", "inf", "1_0", "0x1")
NUMBER_TEXT = re.compile(r"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?")
MARKDOWN_SPECIAL = re.compile(r"([\\`*_{}\[\]()#+\-.!|<>~])")


class NotANumber(ValueError):
    """A field's text that is not one finite number; its message is the reason in words."""


def parse_number(text: Any) -> float:
    """The number a field's whole text says (spaces around it allowed), or NotANumber."""
    typed = str(text).strip()
    if not typed:
        raise NotANumber("empty: type a number")
    if NUMBER_TEXT.fullmatch(typed) is None:
        raise NotANumber(f"not a number: {typed}")
    value = float(typed)
    if not math.isfinite(value):
        raise NotANumber(f"not a finite number: {typed}")
    return value


def number_text(value: float) -> str:
    """How a field shows a number: as short as it is exact to 10 significant digits."""
    return f"{float(value):.10g}"


def markdown_text(text: str) -> str:
    """`text` shown literally in a markdown element (a typed "4*e" is not emphasis)."""
    return MARKDOWN_SPECIAL.sub(r"\\\1", text)


def field_info(dotted: str) -> tuple[str, float | None, float | None]:
    """(description, ge, le) of a dotted config key, from the pydantic schema."""
    rng = field_range(dotted)
    if rng is None:
        raise KeyError(dotted)
    return rng.description, rng.ge, rng.le


def range_text(key: str, scale: float = 1.0, unit: str = "") -> str:
    _, lo, hi = field_info(key)
    if lo is None or hi is None:
        return ""
    return f" [{lo * scale:g}, {hi * scale:g}]{(' ' + unit) if unit else ''}"


def get_key(cfg: BaseModel, dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        node = getattr(node, part)
    return node


@dataclass
class Slot:
    """One declared input. `key`: the config key it edits (None: a local input, e.g. the valve
    test's pulse count, never applied to the configuration). `shown(cfg)` / `partial(view)`
    override the plain key <-> value mapping for inputs that are not one key each;
    `apply(view, who)` replaces update_config (the live PID gains). `numeric`: a number typed as
    text, read whole (parse_number)."""

    name: str
    label: str
    container: str
    order: float
    make: Callable[[Any, float], Any]  # (a browser's gui, order) -> its handle
    key: str | None = None
    scale: float = 1.0
    leased: bool = True  # disabled while someone else holds the control lease
    shown: Callable[[ExperimentConfig], Any] | None = None
    partial: Callable[[FormView], dict[str, Any]] | None = None
    apply: Callable[[FormView, Principal], Any] | None = None
    numeric: bool = False
    observer_note: bool = False  # the line an observer reads beside the disabled buttons
    available: Callable[[], bool] | None = None  # a button's action possible now (else disabled for all)

    @property
    def bound(self) -> bool:
        return self.key is not None or self.partial is not None

    @property
    def has_message(self) -> bool:
        return self.bound or self.numeric


class Form:
    """The declared inputs of the whole dashboard, in declaration order."""

    def __init__(self, ctx: DashboardContext):
        self.ctx = ctx
        self.slots: list[Slot] = []
        self.on_build: list[Callable[[FormView], None]] = []  # per-browser wiring of the tabs
        self._lock = threading.Lock()
        self._noted: set[str] = set()  # the containers that have an observer note

    # -- declaring (at start, inside the tabs' `with tab:` / `with folder:` blocks) ------------------
    def _declare(self, name: str, label: str, make: Callable[[Any, float], Any], **kw: Any) -> Slot:
        taken = {s.name for s in self.slots}
        unique, n = name, 1
        while unique in taken:  # one key in two tabs (the run's duration): two inputs, both followed
            n += 1
            unique = f"{name}#{n}"
        slot = Slot(unique, label, self.ctx.server.gui._get_container_uuid(), _apply_default_order(None), make, **kw)
        if slot.has_message:
            _apply_default_order(None)  # room for the message line under the input
        self.slots.append(slot)
        return slot

    def number(self, gui: Any, label: str, key: str, scale: float = 1.0, unit: str = "", **kw: Any) -> Slot:
        desc, _, _ = field_info(key)
        hint = f"{key}: {desc}{range_text(key, scale, unit)}"
        shown = kw.get("shown")

        def make(g: Any, order: float) -> Any:
            return g.add_text(label, number_text(self._initial(key, scale, shown)), hint=hint, order=order)

        return self._declare(kw.pop("name", key), label, make, key=key, scale=scale, numeric=True, **kw)

    def local_number(self, name: str, label: str, initial: float, hint: str, leased: bool = True) -> Slot:
        """A number of this browser's own, not a configuration key (read with view.number(name))."""
        def make(g: Any, order: float) -> Any:
            return g.add_text(label, number_text(initial), hint=hint, order=order)

        return self._declare(name, label, make, leased=leased, numeric=True)

    def checkbox(self, gui: Any, label: str, key: str, hint: str | None = None, **kw: Any) -> Slot:
        desc, _, _ = field_info(key)
        shown = kw.get("shown")

        def make(g: Any, order: float) -> Any:
            return g.add_checkbox(label, bool(self._initial(key, 1.0, shown)), hint=hint or f"{key}: {desc}", order=order)

        return self._declare(kw.pop("name", key), label, make, key=key, **kw)

    def dropdown(self, gui: Any, label: str, key: str) -> Slot:
        """A choice among the key's allowed values, as the schema lists them."""
        desc, _, _ = field_info(key)
        options = field_choices(key)

        def make(g: Any, order: float) -> Any:
            return g.add_dropdown(label, options, initial_value=str(get_key(self.ctx.service.config, key)),
                                  hint=f"{key}: {desc}", order=order)

        return self._declare(key, label, make, key=key)

    def button(self, name: str, label: str, on_click: Callable[[Any], None],
               available: Callable[[], bool] | None = None, **kw: Any) -> Slot:
        """A button of a controlling action, each browser's own: disabled for an observer, with a
        line saying who has control (one per folder, above its first such button). `available`:
        whether the action is possible at all now (a Cancel while nothing runs is not): disabled for
        everyone while it says no; call `refresh_buttons()` when its answer may have changed."""
        container = self.ctx.server.gui._get_container_uuid()
        if container not in self._noted:
            self._noted.add(container)
            self._declare(f"observer_note:{container}", "", lambda g, o: g.add_markdown("", order=o, visible=False),
                          leased=False, observer_note=True)
        def make(g: Any, order: float) -> Any:
            return g.add_button(label, order=order, disabled=available is not None and not available(), **kw)

        slot = self._declare(name, label, make, available=available)
        self.on_build.append(lambda view: view.handle(slot.name).on_click(on_click))
        return slot

    def refresh_buttons(self) -> None:
        """Every browser's buttons enabled or not, as the lease and their actions' availability say."""
        for view in list(self.ctx.views.values()):
            view.refresh_disabled()

    def local(self, name: str, make: Callable[[Any, float], Any], leased: bool = True) -> Slot:
        """An input of this browser's own that is not a configuration key (read with view.value(name))."""
        return self._declare(name, name, make, leased=leased)

    def _initial(self, key: str, scale: float, shown: Callable[[ExperimentConfig], Any] | None) -> Any:
        cfg = self.ctx.service.config
        value = shown(cfg) if shown is not None else get_key(cfg, key)
        return round(float(value) * scale, 9) if isinstance(value, int | float) and not isinstance(value, bool) else value

    # -- one browser ---------------------------------------------------------------------------------
    def build(self, client: Any) -> FormView:
        view = FormView(self, client)
        for slot in self.slots:
            with self._container(slot.container):
                handle = slot.make(client.gui, slot.order)
                message = (client.gui.add_markdown("", order=slot.order + 0.5, visible=False)
                           if slot.has_message else None)
            view.add(slot, handle, message)
        view.mirror(self.ctx.service.config)
        for wire in self.on_build:
            wire(view)
        return view

    @contextlib.contextmanager
    def _container(self, uuid: str) -> Iterator[None]:
        # client elements nested in the shared (server) tabs and folders: allowed by viser 1.1
        handle = None if uuid == "root" else self.ctx.server.gui._container_handle_from_uuid.get(uuid)
        if handle is None:
            yield
        else:
            with handle:
                yield

    def apply_all(self, view: FormView, who: Principal, extra: list[dict[str, Any]] | None = None) -> ExperimentConfig:
        """Every input of the holder's form at once (Start): validated as a whole, applied only if all is valid."""
        with self._lock:
            cfg = self.ctx.service.update_config(view.partial(extra), who)
        self.ctx.config_changed()
        return cfg


class BoundField:
    """One browser's input of one slot."""

    def __init__(self, view: FormView, slot: Slot, handle: Any, message: Any):
        self.view, self.slot, self.handle, self.message = view, slot, handle, message
        self._timer: threading.Timer | None = None
        # The value the server last put in this input or applied from it. viser stores a browser's
        # value before its callback runs (in a thread pool, late on a loaded host): an input that
        # differs from this holds typing whose apply is still to come.
        self._agreed = handle.value if slot.bound else None
        if slot.bound:
            handle.on_update(self._changed)
        elif slot.numeric:
            handle.on_update(self._typed)

    def number(self) -> float:
        """The number the field shows, or Invalid naming the field and why."""
        try:
            return parse_number(self.handle.value)
        except NotANumber as exc:
            raise Invalid([f"{self.slot.label}: {exc}"]) from None

    def config_value(self) -> Any:
        if self.slot.numeric:
            v: Any = self.number()
            return v / self.slot.scale if self.slot.scale != 1.0 else v
        return self.handle.value

    def display(self, cfg: ExperimentConfig) -> Any:
        v = self.slot.shown(cfg) if self.slot.shown is not None else get_key(cfg, self.slot.key or "")
        if self.slot.numeric:
            return number_text(round(float(v) * self.slot.scale, 9))
        return v

    def partial(self) -> dict[str, Any]:
        if self.slot.partial is not None:
            return self.slot.partial(self.view)
        return nest(self.slot.key or "", self.config_value())

    def editing(self) -> bool:
        return self._timer is not None or self.handle.value != self._agreed

    def mirror(self, cfg: ExperimentConfig, force: bool = False) -> None:
        # leave an input alone while its holder is typing in it (its own apply is still to come)
        if not force and self.editing():
            return
        want = self.display(cfg)
        if self.handle.value != want:
            self.handle.value = want  # programmatic: its callback sees client None and ignores it
        self._agreed = want

    def say(self, text: str) -> None:
        if self.message is None:
            return
        if text:
            content = MESSAGE_PREFIX + markdown_text(text)
            if self.message.content != content:
                self.message.content = content
        if self.message.visible != bool(text):
            self.message.visible = bool(text)

    def say_plain(self, text: str) -> None:
        """The element itself shows `text` (markdown), hidden when empty."""
        if text and self.handle.content != text:
            self.handle.content = text
        if self.handle.visible != bool(text):
            self.handle.visible = bool(text)

    def typing_problem(self) -> str:
        """Why the field's text is not a number ("" when it is one, or the field is not numeric)."""
        if not self.slot.numeric:
            return ""
        try:
            parse_number(self.handle.value)
        except NotANumber as exc:
            return str(exc)
        return ""

    def revert(self, reason: str) -> None:
        """Back to the applied value, with the reason beside the field."""
        self._cancel()
        self.mirror(self.view.form.ctx.service.config, force=True)
        self.say(reason)

    def _cancel(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _typed(self, event: Any) -> None:
        """A local number: its reason under it while its text is not a number (after a pause, so
        that the "1e" on the way to "1e3" is not flashed)."""
        if event.client is None:
            return
        self._cancel()
        self._timer = threading.Timer(DEBOUNCE_S, self._check_typed)
        self._timer.daemon = True
        self._timer.start()

    def _check_typed(self) -> None:
        self._timer = None
        self.say(self.typing_problem())

    def _changed(self, event: Any) -> None:
        if event.client is None:
            return
        holder = self.view.other_holder()
        if holder is not None:
            self.revert(f"read-only: {holder} has control (press Take control to edit)")
            return
        self._cancel()
        self._timer = threading.Timer(DEBOUNCE_S, self._apply, args=(event,))
        self._timer.daemon = True
        self._timer.start()

    def _apply(self, event: Any) -> None:
        self._timer = None
        form, slot = self.view.form, self.slot
        problem = self.typing_problem()
        if problem:  # kept as typed, with the reason: the applied value stays what it was
            self.say(problem)
            return

        def do(who: Principal) -> None:
            with form._lock:
                if slot.apply is not None:
                    slot.apply(self.view, who)
                else:
                    form.ctx.service.update_config(self.partial(), who)
            self.say("")
            self.mirror(form.ctx.service.config, force=True)  # the applied number, as the field shows it
            form.ctx.config_changed()

        form.ctx.act(event, slot.label, do, on_refused=self.revert)


class FormView:
    """One browser's inputs (its own viser handles), by slot name."""

    def __init__(self, form: Form, client: Any):
        self.form, self.client = form, client
        self.fields: dict[str, BoundField] = {}
        self.read_only: bool | None = None

    def add(self, slot: Slot, handle: Any, message: Any) -> None:
        self.fields[slot.name] = BoundField(self, slot, handle, message)

    def handle(self, name: str) -> Any:
        return self.fields[name].handle

    def value(self, name: str) -> Any:
        return self.fields[name].handle.value

    def number(self, name: str) -> float:
        """A numeric field's number, or Invalid naming the field and why."""
        return self.fields[name].number()

    def who(self) -> Principal | None:
        return self.form.ctx.principal(self.client.client_id)

    def other_holder(self) -> str | None:
        """The name of whoever else holds the control lease, or None (mine, or nobody's)."""
        st = self.form.ctx.service.lease.state()
        who = self.who()
        if st.holder_id is None or (who is not None and st.holder_id == who.id):
            return None
        return st.holder

    def partial(self, extra: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        """Every bound input's keys; Invalid naming every numeric field whose text is not a number."""
        problems = [f"{f.slot.label}: {f.typing_problem()}" for f in self.fields.values()
                    if f.slot.bound and f.typing_problem()]
        if problems:
            raise Invalid(problems)
        out: dict[str, Any] = {}
        for f in self.fields.values():
            if f.slot.bound:
                out = deep_merge(out, f.partial())
        for e in extra or []:
            out = deep_merge(out, e)
        return out

    def mirror(self, cfg: ExperimentConfig) -> None:
        for f in self.fields.values():
            if f.slot.bound:
                f.mirror(cfg)

    def set_read_only(self, read_only: bool, note: str = "") -> None:
        """`note`: what an observer reads beside the disabled buttons (who has control, how to take it)."""
        for f in self.fields.values():
            if f.slot.observer_note:
                f.say_plain(note if read_only else "")
        if read_only == self.read_only:
            return
        self.read_only = read_only
        self.refresh_disabled()
        for f in self.fields.values():
            if f.slot.leased and read_only:  # someone else took control: typing not yet applied is dropped
                f._cancel()
                if f.slot.bound:
                    f.mirror(self.form.ctx.service.config, force=True)

    def refresh_disabled(self) -> None:
        for f in self.fields.values():
            if f.slot.leased:
                want = bool(self.read_only) or (f.slot.available is not None and not f.slot.available())
                if f.handle.disabled != want:
                    f.handle.disabled = want

    def close(self) -> None:
        for f in self.fields.values():
            f._cancel()
