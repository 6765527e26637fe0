"""The parameters `ppam identify` can estimate: dotted config keys with their search bounds.

The thesis leaves exactly these to be measured on the rig (L1397, L1444, L1013-1015, L1536,
L1568-1572): the mass at the link end, joint friction, the muscle's force and volume functions
(scale factors on the fits of Tables 2.1/2.2: "no experimental data on the volume", L1536), the
polytropic exponent, the dead volume of fittings and tubing, and the valves' ISO 6358 conductance
and critical pressure ratio.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from ppam_core.config import ConfigError, ExperimentConfig, _field_range, build_config
from ppam_core.signals import SIGNAL_NAMES


@dataclass(frozen=True)
class MenuEntry:
    key: str  # dotted config key; `[i]` addresses one element of a list-valued key
    bounds: tuple[float, float]  # default search bounds, inside the schema's range
    unit: str
    description: str
    needs: tuple[str, ...]  # record channels the parameter acts through (for the "needed channels" check)


PRESSURES_AND_VALVES = ("p1_bar", "p2_bar", "valves")
ANGLE = ("theta_rad",)

MENU: dict[str, MenuEntry] = {e.key: e for e in (
    MenuEntry("model.pendulum.m1_kg", (1.0, 12.0), "kg", "point mass at the link end (inertia and gravity moment)", ANGLE),
    MenuEntry("model.pendulum.friction_nms", (0.0, 2.0), "N m s/rad", "viscous joint friction", ANGLE),
    MenuEntry("model.muscle.force_scale", (0.5, 1.5), "", "the muscle's force function / the fit of Table 2.1",
              ANGLE + PRESSURES_AND_VALVES),
    MenuEntry("model.muscle.volume_scale", (0.5, 1.5), "", "the muscle's volume function / the fit of Table 2.2",
              PRESSURES_AND_VALVES),
    MenuEntry("model.pneumatics.polytropic_n", (1.0, 1.4), "", "polytropic exponent of (3.17)", PRESSURES_AND_VALVES),
    MenuEntry("model.pneumatics.dead_volume_ml", (0.0, 50.0), "ml",
              "dead volume of fittings and tubing per muscle (with the volume fit's offset: both are a constant volume)",
              PRESSURES_AND_VALVES),
    MenuEntry("model.pneumatics.valve_c", (5.0, 80.0), "Std.l/min/bar", "ISO 6358 conductance per valve",
              PRESSURES_AND_VALVES),
    MenuEntry("model.pneumatics.valve_b", (0.05, 0.6), "", "ISO 6358 critical pressure ratio", PRESSURES_AND_VALVES),
    *(MenuEntry(f"model.pneumatics.valve_c_scale[{i}]", (0.2, 1.5), "", f"conductance of valve signal {i} "
                f"({name}) / valve_c", PRESSURES_AND_VALVES) for i, name in enumerate(SIGNAL_NAMES)),
    MenuEntry("model.pneumatics.leak_c", (0.0, 5.0), "Std.l/min/bar", "the same leak on both muscles",
              PRESSURES_AND_VALVES),
    *(MenuEntry(f"model.pneumatics.leak_c[{i}]", (0.0, 5.0), "Std.l/min/bar", f"leak of muscle {i + 1}",
                PRESSURES_AND_VALVES) for i in range(2)),
)}

_INDEXED = re.compile(r"^(?P<base>[a-z0-9_.]+)\[(?P<index>\d+)\]$")


def menu_text() -> str:
    return "\n".join(f"  {e.key} [{e.bounds[0]:g}, {e.bounds[1]:g}] {e.unit}: {e.description}" for e in MENU.values())


def _is_config_key(key: str) -> bool:
    node: Any = ExperimentConfig
    for part in key.split("."):
        fields = getattr(node, "model_fields", None)
        if fields is None or part not in fields:
            return False
        node = fields[part].annotation
    return True


def entry_for(key: str) -> MenuEntry:
    """The menu entry of `key`; an unknown key and a config key outside the menu are refused by name."""
    if key in MENU:
        return MENU[key]
    m = _INDEXED.match(key)
    base = m.group("base") if m else key
    if not _is_config_key(base):
        raise ConfigError([f"--params {key}: unknown key (identifiable parameters:\n{menu_text()})"])
    raise ConfigError([f"--params {key}: a configuration key, but not one ppam identify can estimate "
                       f"(identifiable parameters:\n{menu_text()})"])


def parse_keys(text: str) -> list[MenuEntry]:
    keys = [k.strip() for k in text.split(",") if k.strip()]
    if not keys:
        raise ConfigError(["--params: give at least one key"])
    if len(set(keys)) != len(keys):
        raise ConfigError([f"--params {text}: a key is repeated"])
    return [entry_for(k) for k in keys]


def _split(key: str) -> tuple[list[str], int | None]:
    m = _INDEXED.match(key)
    return (m.group("base").split("."), int(m.group("index"))) if m else (key.split("."), None)


def config_value(cfg: ExperimentConfig, key: str) -> float:
    """The key's value; a list-valued key without an index (leak_c: both muscles) gives its first."""
    parts, index = _split(key)
    node: Any = cfg
    for part in parts:
        node = getattr(node, part)
    if isinstance(node, list):
        node = node[index or 0]
    return float(node)


def with_values(cfg: ExperimentConfig, values: dict[str, float]) -> ExperimentConfig:
    """A copy of cfg with the dotted keys set (`key[i]` one element, a bare list key every element)."""
    data = cfg.model_dump()
    for key, value in values.items():
        parts, index = _split(key)
        node = data
        for part in parts[:-1]:
            node = node[part]
        current = node[parts[-1]]
        if isinstance(current, list):
            node[parts[-1]] = [value if index is None or i == index else v for i, v in enumerate(current)]
        else:
            node[parts[-1]] = value
    return build_config(data)


def check_bounds(entry: MenuEntry, bounds: tuple[float, float], nominal: float) -> None:
    lo, hi = bounds
    allowed = _field_range(tuple(_split(entry.key)[0])) or "schema range"
    if not lo < hi:
        raise ConfigError([f"--bounds {entry.key}={lo:g}:{hi:g}: the lower bound must be below the upper"])
    if not lo <= nominal <= hi:
        raise ConfigError([f"--bounds {entry.key}={lo:g}:{hi:g}: exclude the nominal value {nominal:g} "
                           "(the fit starts from it)"])
    try:
        with_values(ExperimentConfig(), {entry.key: lo})
        with_values(ExperimentConfig(), {entry.key: hi})
    except ConfigError:
        raise ConfigError([f"--bounds {entry.key}={lo:g}:{hi:g}: outside the key's {allowed}"]) from None
