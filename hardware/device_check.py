"""The card against its channel map, before anything is opened (`ppam rig-check --backend
nidaq`'s first rows): the device is there and of a product type the map was written for, every
channel and terminal the map names exists on it, each pressure range is one of its input
ranges, and (hardware-timed maps) the sample clock can be routed and the valve lines can be
hardware-timed. Each row is a rig-check row {"name", "pass", "detail"}, the detail in words.
Only device properties are read: no task is created, no line driven.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

from hardware.channel_map import ChannelMap
from hardware.nidaq_rig import NEEDS_DAQMX, NidaqUnavailable, driver_message


def _row(name: str, ok: bool, detail: str) -> dict:
    return {"name": name, "pass": ok, "detail": detail}


def _in_range(lo_v: float, hi_v: float, flat_ranges_v: list[float]) -> bool:
    pairs = zip(flat_ranges_v[::2], flat_ranges_v[1::2], strict=True)
    return any(lo <= lo_v and hi_v <= hi for lo, hi in pairs)


def check_device(cm: ChannelMap, nx: ModuleType | Any) -> list[dict]:
    """The rows; an absent device is one failing row (nothing else can be checked)."""
    try:
        names = nx.system.System.local().devices.device_names
    except nx.errors.DaqNotFoundError as exc:
        raise NidaqUnavailable(f"{NEEDS_DAQMX} ({driver_message(exc)})") from exc
    if cm.device not in names:
        return [_row(f"device {cm.device}", False,
                     f"NI-DAQmx has no device {cm.device} (it sees {', '.join(names) or 'none'}): check `nilsdev`, "
                     f"or set `device` in the channel map")]
    dev = nx.system.Device(cm.device)
    product = dev.product_type
    rows = [_row(f"device {cm.device}", not cm.product_types or product in cm.product_types,
                 product if not cm.product_types or product in cm.product_types else
                 f"a {product}, but the channel map '{cm.name}' is written for {' or '.join(cm.product_types)}")]
    q = cm.qualified
    ai = set(dev.ai_physical_chans.channel_names)
    ranges_v = list(dev.ai_voltage_rngs)
    for muscle in (1, 2):
        p = cm.pressure_for(muscle)
        name = f"pressure {muscle} ({q(p.channel)})"
        if q(p.channel) not in ai:
            rows.append(_row(name, False, f"the {product} has no analog input {q(p.channel)}"))
        elif not _in_range(p.range_min_v, p.range_max_v, ranges_v):
            pairs = ", ".join(f"{lo:g} to {hi:g} V" for lo, hi in zip(ranges_v[::2], ranges_v[1::2], strict=True))
            rows.append(_row(name, False, f"range {p.range_min_v:g} to {p.range_max_v:g} V is not one the {product} "
                                          f"measures ({pairs})"))
        else:
            rows.append(_row(name, True, f"{p.terminal}, {p.range_min_v:g} to {p.range_max_v:g} V"))
    enc = cm.encoder
    terminals = set(dev.terminals)
    missing = [t for t in (enc.source_terminal, enc.direction_terminal) if t and t not in terminals]
    counters = set(dev.ci_physical_chans.channel_names)
    rows.append(_row(f"encoder ({q(enc.counter)})", q(enc.counter) in counters and not missing,
                     f"the {product} has no counter {q(enc.counter)}" if q(enc.counter) not in counters else
                     f"the {product} has no terminal {', '.join(missing)}" if missing else enc.kind))
    do_lines = set(dev.do_lines.channel_names)
    ao = set(dev.ao_physical_chans.channel_names)
    for n, o in cm.outputs():
        have = do_lines if o.kind == "do" else ao
        kind = "digital output line" if o.kind == "do" else "analog output"
        ok = q(o.line) in have
        rows.append(_row(f"{n} ({q(o.line)})", ok, (f"{kind}" + (", low when open" if o.active_low else ""))
                         if ok else f"the {product} has no {kind} {q(o.line)}"))
    if cm.estop is not None:
        ok = q(cm.estop.line) in set(dev.di_lines.channel_names)
        rows.append(_row(f"e-stop ({q(cm.estop.line)})", ok,
                         "digital input line" if ok else f"the {product} has no digital input line {q(cm.estop.line)}"))
    if cm.timing == "hwtsp":
        rows.append(_clock_row(cm, nx, product, terminals, do_lines))
    return rows


def _clock_row(cm: ChannelMap, nx: Any, product: str, terminals: set[str], do_lines: set[str]) -> dict:
    """Hardware-timed single point: the counter and the valve lines follow the AI sample clock."""
    clock = cm.sample_clock_source
    name = f"sample clock ({clock})"
    if clock not in terminals:
        return _row(name, False, f"the {product} has no terminal {clock} to route to the counter and the valve lines")
    static = [cm.qualified(o.line) for o in cm.valves.values() if o.kind == "do" and cm.qualified(o.line) in do_lines
              and not nx.system.PhysicalChannel(cm.qualified(o.line)).do_samp_clk_supported]
    if static:
        return _row(name, False, f"the {product} cannot hardware-time {', '.join(static)} (static lines only): put the "
                                 "valves on lines that can be, or set timing = \"software\" in the channel map")
    return _row(name, True, "the counter and the valve lines can follow it")
