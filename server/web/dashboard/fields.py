"""GUI inputs bound to configuration keys.

Each input edits one dotted key of the service's configuration. Mantine number inputs report
every keystroke, so a change is checked after a short pause (DEBOUNCE_S): a valid value becomes
the configuration at once (GET /api/config shows it), an invalid one brings a notification
naming the key and its allowed range and the configuration stays as it was. Start always reads
every input again and validates the whole configuration, so no half-typed value can start.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

from ppam_core.config import ExperimentConfig, deep_merge, field_range, nest
from server.web.dashboard.context import DashboardContext

DEBOUNCE_S = 0.6


def field_info(dotted: str) -> tuple[str, float | None, float | None]:
    """(description, ge, le) of a dotted config key, from the pydantic schema."""
    rng = field_range(dotted)
    if rng is None:
        raise KeyError(dotted)
    return rng.description, rng.ge, rng.le


def get_key(cfg: BaseModel, dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        node = getattr(node, part)
    return node


class BoundField:
    """One input <-> one key; `scale` converts config units to display units (e.g. s -> ms)."""

    def __init__(self, form: Form, handle: Any, key: str, scale: float = 1.0,
                 on_applied: Callable[[], None] | None = None):
        self.form, self.handle, self.key, self.scale = form, handle, key, scale
        self.on_applied = on_applied
        self._timer: threading.Timer | None = None
        self._edited_at = -1e9
        handle.on_update(self._changed)

    def config_value(self) -> Any:
        v = self.handle.value
        if self.scale != 1.0 and isinstance(v, int | float) and not isinstance(v, bool):
            return float(v) / self.scale
        return v

    def display(self, cfg: ExperimentConfig) -> Any:
        v = get_key(cfg, self.key)
        if self.scale != 1.0 and isinstance(v, int | float):
            return round(v * self.scale, 9)
        return v

    def partial(self) -> dict[str, Any]:
        return nest(self.key, self.config_value())

    def mirror(self, cfg: ExperimentConfig) -> None:
        # leave an input alone while someone is typing in it (its own apply is still to come)
        if time.monotonic() - self._edited_at < 3 * DEBOUNCE_S:
            return
        want = self.display(cfg)
        if self.handle.value != want:
            self.handle.value = want  # programmatic: its callback sees client None and ignores it

    def _changed(self, event: Any) -> None:
        if event.client is None:
            return
        self._edited_at = time.monotonic()
        if self._timer is not None:
            self._timer.cancel()
        self._timer = threading.Timer(DEBOUNCE_S, self.form.apply, args=(self, event))
        self._timer.daemon = True
        self._timer.start()


class Form:
    """All bound inputs of the dashboard, so Start and the mirror see every one."""

    def __init__(self, ctx: DashboardContext):
        self.ctx = ctx
        self.fields: list[BoundField] = []
        # inputs that are not one key each (the disc check boxes): functions giving their partial
        self.providers: list[Callable[[], dict[str, Any]]] = []
        self._lock = threading.Lock()

    def bind(self, handle: Any, key: str, scale: float = 1.0, on_applied: Callable[[], None] | None = None) -> Any:
        self.fields.append(BoundField(self, handle, key, scale, on_applied))
        return handle

    def number(self, gui: Any, label: str, key: str, scale: float = 1.0, unit: str = "", step: float | None = None,
               on_applied: Callable[[], None] | None = None) -> Any:
        desc, lo, hi = field_info(key)
        rng = "" if lo is None or hi is None else f" [{lo * scale:g}, {hi * scale:g}]{(' ' + unit) if unit else ''}"
        value = get_key(self.ctx.service.config, key)
        # No min/max on the input: a bound would silently clamp what was typed; the notification says why instead.
        handle = gui.add_number(label, round(float(value) * scale, 9), step=step, hint=f"{key}: {desc}{rng}")
        return self.bind(handle, key, scale, on_applied)

    def checkbox(self, gui: Any, label: str, key: str, on_applied: Callable[[], None] | None = None) -> Any:
        desc, _, _ = field_info(key)
        handle = gui.add_checkbox(label, bool(get_key(self.ctx.service.config, key)), hint=f"{key}: {desc}")
        return self.bind(handle, key, on_applied=on_applied)

    def dropdown(self, gui: Any, label: str, key: str, options: tuple[str, ...],
                 on_applied: Callable[[], None] | None = None) -> Any:
        desc, _, _ = field_info(key)
        handle = gui.add_dropdown(label, options, initial_value=str(get_key(self.ctx.service.config, key)),
                                  hint=f"{key}: {desc}")
        return self.bind(handle, key, on_applied=on_applied)

    def partial(self, extra: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in self.fields:
            out = deep_merge(out, f.partial())
        for provide in self.providers:
            out = deep_merge(out, provide())
        for e in extra or []:
            out = deep_merge(out, e)
        return out

    def apply(self, field: BoundField, event: Any) -> None:
        """One field's new value into the configuration (or a notification saying why not)."""
        self.apply_partial(event, field.handle.label, field.partial(), field.on_applied)

    def apply_partial(self, event: Any, label: str, partial: dict[str, Any],
                      on_applied: Callable[[], None] | None = None) -> None:
        def do(who: Any) -> None:
            with self._lock:
                self.ctx.service.update_config(partial, who)
            if on_applied is not None:
                on_applied()
            self.ctx.config_changed()

        self.ctx.act(event, label, do)

    def apply_all(self, who: Any, extra: list[dict[str, Any]] | None = None) -> ExperimentConfig:
        """Every input at once (Start): validated as a whole, applied only if all is valid."""
        with self._lock:
            cfg = self.ctx.service.update_config(self.partial(extra), who)
        self.ctx.config_changed()
        return cfg

    def mirror(self) -> None:
        cfg = self.ctx.service.config
        for f in self.fields:
            f.mirror(cfg)
