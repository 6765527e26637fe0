"""Where every signal is wired: the channel map, read from a TOML file (SPEC §11).

Two maps ship with the package: `thesis_at_mio_16e_10` (the thesis's wiring: AI6/AI7 NRSE,
a counter with hardware up/down, DIO lines without DIO6 plus AO0 used as a 0/5 V line; the
AT-MIO-16E-10 itself is an ISA card that NI-DAQmx does not drive, so this map documents the
wiring, software-timed) and `modern_x_series` (a PCIe-63xx X-series card, hardware-timed single
point: angular-encoder counter channel, X4, index re-zero; supply, vent, e-stop).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ppam_core.config import ConfigError, describe_validation_error, parse_toml, read_toml_text
from ppam_core.sensors import NOMINAL_OFFSET_V, NOMINAL_RANGE_V, NOMINAL_SENSITIVITY_V_PER_BAR
from ppam_core.signals import SIGNAL_NAMES

MAPS_DIR = Path(__file__).parent / "channel_maps"
DEFAULT_MAP = "modern_x_series"  # a card NI-DAQmx drives (the thesis's AT-MIO-16E-10 is not one)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class EncoderMap(_Strict):
    kind: Literal["count_edges", "angular"] = Field(..., description="count_edges = counter with hardware up/down")
    counter: str = "ctr0"
    source_terminal: str | None = None  # count_edges: the CLK input
    direction_terminal: str | None = None  # count_edges: the UP/DOWN input
    decoding: Literal["X1", "X2", "X4"] = "X4"
    pulses_per_rev: int = Field(1024, ge=1, le=1_000_000)
    counts_per_rev: int = Field(4096, ge=1, le=4_000_000)
    counter_bits: Literal[24, 32] = 32  # the register width: negative counts wrap around it
    z_index: bool = False
    z_index_count: int = 0

    @model_validator(mode="after")
    def _count_edges_terminals(self) -> EncoderMap:
        if self.kind == "count_edges" and not self.direction_terminal:
            raise ValueError("encoder.direction_terminal is required for kind = 'count_edges' (hardware up/down)")
        return self


class PressureChannel(_Strict):
    muscle: Literal[1, 2]
    channel: str
    terminal: Literal["NRSE", "RSE", "DIFF"] = "NRSE"
    range_min_v: float = NOMINAL_RANGE_V[0]
    range_max_v: float = NOMINAL_RANGE_V[1]
    valid_min_v: float = Field(0.4, description="below: open wire or dead sensor")
    valid_max_v: float = Field(9.5, description="above: short or saturated amplifier")
    offset_v: float = Field(NOMINAL_OFFSET_V, description="nominal volts at 0 bar abs (until calibrated)")
    sensitivity_v_per_bar: float = Field(NOMINAL_SENSITIVITY_V_PER_BAR, gt=0.0,
                                         description="nominal volts per bar (until calibrated)")


class OutputLine(_Strict):
    kind: Literal["do", "ao"] = "do"
    line: str
    on_v: float = 5.0  # ao used as a digital line
    off_v: float = 0.0
    # do: the line is low when the valve is open. For a normally-open valve (exhaust, vent)
    # on a driver that energises on a high line: then a line that is low or undriven (power-up,
    # cable off, card off) leaves the valve de-energised, i.e. open, which is its safe state.
    active_low: bool = False


class EstopLine(_Strict):
    line: str
    active_low: bool = True  # a normally-closed contact reads 1 when all is well


class ChannelMap(_Strict):
    name: str
    device: str = "Dev1"
    # the NI product types (DAQmx Dev.ProductType) this wiring was written for; the rig check's
    # device check refuses any other
    product_types: tuple[str, ...] = ()
    # hwtsp: the card's sample clock paces the loop (PCIe/PXIe X-series); software: on-demand I/O
    # paced by the loop's own deadline clock (USB X-series and devices without HWTSP)
    timing: Literal["hwtsp", "software"] = "hwtsp"
    sample_clock: str | None = Field(None, description="what the counter and outputs follow (default /<device>/ai/SampleClock)")
    encoder: EncoderMap
    pressure: tuple[PressureChannel, PressureChannel]
    valves: dict[str, OutputLine]
    supply: OutputLine | None = None
    vent: OutputLine | None = None
    estop: EstopLine | None = None
    # The card's own watchdog timer (X-series): if the loop stops resetting it for this long (the
    # rig process frozen, hung in the driver, its threads starved), the card itself drives every
    # valve line, the supply and the vent to their safe levels and ignores writes until the rig
    # re-arms it. Longer than the loop's own watchdog (20 periods, at most 0.2 s), which acts
    # first while the process still runs. None: the device has no watchdog timer (E-series).
    card_watchdog_s: float | None = Field(None, ge=0.25, le=30.0,
                                          description="the card's watchdog timer timeout (s); None: none")

    @model_validator(mode="after")
    def _complete(self) -> ChannelMap:
        missing = [s for s in SIGNAL_NAMES if s not in self.valves]
        extra = [s for s in self.valves if s not in SIGNAL_NAMES]
        if missing or extra:
            raise ValueError(f"valves must map exactly {', '.join(SIGNAL_NAMES)}"
                             + (f"; missing {missing}" if missing else "") + (f"; unknown {extra}" if extra else ""))
        if sorted(p.muscle for p in self.pressure) != [1, 2]:
            raise ValueError("pressure must list muscle 1 and muscle 2 once each")
        analog = [f"{n} ({o.line})" for n, o in self.outputs() if o.kind == "ao"]
        if self.card_watchdog_s is not None and analog:
            raise ValueError("card_watchdog_s: the card's watchdog timer holds digital lines only, and these outputs "
                             f"are analog: {', '.join(analog)} (move them to DO lines, or set no card_watchdog_s)")
        return self

    def outputs(self) -> list[tuple[str, OutputLine]]:
        """Every output the rig drives: the 8 valve signals, then supply and vent where mapped."""
        return [*((s, self.valves[s]) for s in SIGNAL_NAMES),
                *((n, o) for n, o in (("supply", self.supply), ("vent", self.vent)) if o is not None)]

    @property
    def sample_clock_source(self) -> str:
        return self.sample_clock or f"/{self.device}/ai/SampleClock"

    def pressure_for(self, muscle: int) -> PressureChannel:
        return next(p for p in self.pressure if p.muscle == muscle)

    def qualified(self, name: str) -> str:
        """'ai6' -> 'Dev1/ai6'; names that already carry a device or a '/' terminal pass through."""
        if name.startswith("/") or name.startswith(self.device + "/"):
            return name
        return f"{self.device}/{name}"


def parse_channel_map(toml_text: str) -> ChannelMap:
    data = parse_toml(toml_text, "channel map")
    try:
        return ChannelMap.model_validate(data)
    except ValidationError as exc:
        raise ConfigError([f"channel map: {p}" for p in describe_validation_error(exc)]) from None


def load_channel_map(name_or_path: str | Path = DEFAULT_MAP) -> ChannelMap:
    """A shipped map by name (see MAPS_DIR) or a TOML file by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = MAPS_DIR / f"{name_or_path}.toml"
    return parse_channel_map(read_toml_text(path, f"channel map {name_or_path}"))
