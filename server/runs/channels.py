"""The display channels of a run: the names, units and groups the plot workspace, the samples
endpoint and the MCAP export share, computed from the stored columns (ppam_core.records.COLUMNS).

The names are those of the live telemetry window (server.web.telemetry_hub.WINDOW_CHANNELS),
so a live plot and a stored run's plot pick channels by the same name. Pressures are the
controller's gauge pressures (SPEC: "Controller-level pressures are gauge pressures in bar").

A run's live sample leaves the loop as its record row, untouched (`RowTelemetry`); it is put in
display units (`telemetry_in_units`) in the web process: where it is unpickled (the rig
process's telemetry queue) or, handed over within one process, by the telemetry hub.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ppam_core.records import COL, SIGNAL_COLUMNS
from ppam_core.signals import N_SIGNALS, SIGNAL_NAMES, valve_counts_of

ANGLE_PLOT = "Angle"
M1_PLOT = "Muscle 1 pressure and valve actions"
M2_PLOT = "Muscle 2 pressure and valve actions"
TORQUE_PLOT = "Torque and stiffness parameter"


@dataclass(frozen=True)
class Channel:
    name: str
    label: str
    unit: str
    group: str  # MCAP topic / plot family: angle, pressures, valves, p_s, torques
    color: str  # its line in the workspace: a desired channel blue, its measurement red
    plot: str | None = None  # the default plot the workspace opens it in, None: only on request
    desired: bool = False  # a reference (drawn dashed), not a measurement
    drawn_negative: bool = False  # exhausts below the axis, inlets above: one valve plot reads both


CHANNELS = (
    Channel("theta_des_deg", "angle desired", "deg", "angle", "#1f77b4", ANGLE_PLOT, desired=True),
    Channel("theta_deg", "angle measured", "deg", "angle", "#d62728", ANGLE_PLOT),
    Channel("omega_deg_s", "angular velocity (as the controller used it)", "deg/s", "angle", "#8c564b"),
    Channel("p1_des_bar", "muscle 1 pressure desired", "bar gauge", "pressures", "#1f77b4", M1_PLOT, desired=True),
    Channel("p1_bar", "muscle 1 pressure measured", "bar gauge", "pressures", "#d62728", M1_PLOT),
    Channel("p2_des_bar", "muscle 2 pressure desired", "bar gauge", "pressures", "#1f77b4", M2_PLOT, desired=True),
    Channel("p2_bar", "muscle 2 pressure measured", "bar gauge", "pressures", "#d62728", M2_PLOT),
    Channel("m1_inlets", "muscle 1 inlet valves open", "valves", "valves", "#2ca02c", M1_PLOT),
    Channel("m1_exhausts", "muscle 1 exhaust valves open", "valves", "valves", "#9467bd", M1_PLOT, drawn_negative=True),
    Channel("m2_inlets", "muscle 2 inlet valves open", "valves", "valves", "#2ca02c", M2_PLOT),
    Channel("m2_exhausts", "muscle 2 exhaust valves open", "valves", "valves", "#9467bd", M2_PLOT, drawn_negative=True),
    Channel("torque_des_nm", "torque computed", "Nm", "torques", "#1f77b4", TORQUE_PLOT, desired=True),
    Channel("torque_nm", "torque of the muscles", "Nm", "torques", "#d62728", TORQUE_PLOT),
    Channel("ps_nm", "stiffness parameter p_s", "Nm", "p_s", "#ff7f0e", TORQUE_PLOT),
)
BY_NAME = {c.name: c for c in CHANNELS}
GROUPS = tuple(dict.fromkeys(c.group for c in CHANNELS))
VALVE_SIGNALS = SIGNAL_NAMES
VALVE_CHANNELS = tuple(c.name for c in CHANNELS if c.group == "valves")


def open_valves(signals: np.ndarray) -> dict[str, np.ndarray]:
    """The valve channels of rows of 8 signals (n, 8): valves open, not signals, so an open
    exhaust pair counts 2 (inlets 0-2, exhausts 0/2/4), as the studies' figures count them."""
    counts: dict[str, np.ndarray] = {}
    for m in (1, 2):
        counts[f"m{m}_inlets"], counts[f"m{m}_exhausts"] = valve_counts_of(signals, m)
    return counts


def with_valve_counts(msg: dict) -> dict:
    """A telemetry message with its valve channels added (m1_inlets ... m2_exhausts), computed
    once in the web process for the live window and every viewer."""
    signals = np.asarray(msg.get("signals") or (0,) * N_SIGNALS, dtype=float).reshape(1, N_SIGNALS)
    msg.update({name: float(v[0]) for name, v in open_valves(signals).items()})
    return msg


def channel_values(rows: np.ndarray, name: str) -> np.ndarray:
    """One display channel of stored rows (ticks, len(COLUMNS))."""
    if name in ("theta_deg", "theta_des_deg", "omega_deg_s"):
        # the velocity the controller used: the true one is unknown (NaN) on the card
        stored = {"theta_deg": "theta_rad", "theta_des_deg": "theta_des_rad", "omega_deg_s": "omega_used_rad_s"}[name]
        return np.degrees(rows[:, COL[stored]])
    if name in VALVE_CHANNELS:
        return open_valves(rows[:, SIGNAL_COLUMNS])[name]
    if name in BY_NAME:
        return rows[:, COL[name]]
    raise KeyError(name)


def parse_channels(text: str | None) -> tuple[str, ...]:
    """A comma-separated channel list (None or empty: all); unknown names raise ValueError naming them."""
    if not text:
        return tuple(BY_NAME)
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        raise ValueError(f"channels: unknown {', '.join(unknown)} (allowed: {', '.join(BY_NAME)})")
    return names


def catalog() -> list[dict]:
    return [dataclasses.asdict(c) for c in CHANNELS]


def idle_telemetry(t_s: float, theta_rad: float, p1_gauge_bar: float, p2_gauge_bar: float, signals: list[int],
                   tripped: bool, state: str) -> dict:
    """The idle monitor's sample between runs, already in display units: the measured channels
    only (nothing is desired between runs), no run."""
    return {"kind": "telemetry", "run_id": None, "tick": None, "t_s": t_s, "theta_deg": math.degrees(theta_rad),
            "p1_bar": p1_gauge_bar, "p2_bar": p2_gauge_bar, "signals": signals, "tripped": tripped, "state": state}


class RowTelemetry(dict):
    """A run's live sample as the loop sends it: kind, run_id, tick, t_s, tripped and `row`, the
    tick's record row (ppam_core.records.COLUMNS, their units). Pickled (to the web process) it
    is rebuilt by `telemetry_in_units`, so the receiver gets the sample in display units."""

    def __reduce__(self):  # noqa: ANN204 - pickle's protocol
        return telemetry_in_units, (dict(self),)


def telemetry_in_units(msg: dict) -> dict:
    """A live sample in display units: t_s, every display channel but the valve counts (which
    `with_valve_counts` adds, once, in the telemetry hub) and signals (8 ints) from its `row`
    (removed); a message without a row (the idle monitor's, already in these units) as it is."""
    row = msg.pop("row", None)
    if row is None:
        return msg
    rows = np.asarray(row, dtype=np.float64).reshape(1, -1)
    msg["t_s"] = float(rows[0, COL["t_s"]])
    msg.update({c.name: float(channel_values(rows, c.name)[0]) for c in CHANNELS if c.name not in VALVE_CHANNELS})
    msg["signals"] = [int(x) for x in rows[0, SIGNAL_COLUMNS]]
    return msg
