"""The experiment configuration: one pydantic schema for TOML files, the CLI, the API and the UI.

Keys and defaults follow DESIGN.md and SPEC.md; every numeric field carries the range the
physics allows, and an unknown key is refused by name.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class TrajectoryConfig(_Section):
    kind: Literal["sine", "chirp"] = Field("sine", description="desired trajectory shape")
    amplitude_deg: float = Field(5.0, ge=0.0, le=20.0, description="sine amplitude (deg)")
    offset_deg: float = Field(0.0, ge=-15.0, le=15.0, description="centre of the motion (deg)")
    frequency_hz: float = Field(2.0, ge=0.1, le=4.0, description="frequency; chirp start (Hz)")
    frequency_end_hz: float = Field(2.0, ge=0.1, le=4.0, description="chirp end frequency (Hz)")
    sweep_s: float = Field(5.0, ge=0.1, le=600.0, description="chirp sweep time (s)")
    release_s: float | None = Field(
        None, ge=0.0, le=600.0, description="free oscillation: close every valve from this time (s)"
    )
    release_valves: Literal["closed", "vented"] = Field(
        "closed", description="free oscillation with the muscles closed (n, dead volume show) or vented "
                              "(exhausts open: inertia and friction alone)"
    )
    initial_angle_deg: float = Field(
        0.0, ge=-30.0, le=30.0, description="rest angle the smooth initial trajectory starts from (deg)"
    )
    approach_s: float = Field(
        0.0, ge=0.0, le=10.0, description="duration of the smooth initial trajectory; 0 = none (s)"
    )
    hold_s: float = Field(0.0, ge=0.0, le=10.0, description="hold at the start point after it (s)")
    approach_ps_nm: float = Field(
        30.0, ge=1.0, le=60.0, description="stiffness parameter during approach and hold (Nm)"
    )

    @model_validator(mode="after")
    def _within_joint_range(self) -> TrajectoryConfig:
        reach = abs(self.offset_deg) + self.amplitude_deg
        if reach > 30.0:
            raise ValueError(
                f"trajectory.offset_deg + trajectory.amplitude_deg = {reach:g} deg: "
                "must stay within [0, 30] deg (muscle contraction 5-35 %)"
            )
        return self


class RunConfig(_Section):
    duration_s: float = Field(6.0, ge=0.1, le=600.0, description="acquisition time (s)")


class LoopConfig(_Section):
    """The real-time loop's overrun policy (on the card; the simulated rig only counts misses)."""

    overrun_trip: int = Field(
        10, ge=1, le=250,
        description="on the card: this many missed deadlines within 250 ticks trip the loop "
                    "(the simulated rig counts and reports them, never trips)",
    )


class EnergyConfig(_Section):
    start_s: float = Field(2.0, ge=0.0, le=600.0, description="energy accounting starts here (s)")


class BangBangConfig(_Section):
    """Pressure reaction levels (Figure 3.2) in mbar; `table` picks Table 4.1 or 4.4."""

    table: Literal["4.1", "4.4", "custom"] = Field(
        "4.1", description="4.1 = simulation levels, 4.4 = pressure-dependent physical levels"
    )
    a_mbar: float = Field(-120.0, ge=-1000.0, le=0.0, description="open all exhausts below")
    b_mbar: float = Field(-60.0, ge=-1000.0, le=0.0, description="open one exhaust pair below")
    c_mbar: float = Field(-50.0, ge=-1000.0, le=0.0, description="close exhausts above")
    d_mbar: float = Field(50.0, ge=0.0, le=1000.0, description="close inlets below")
    e_mbar: float = Field(60.0, ge=0.0, le=1000.0, description="open one inlet above")
    f_mbar: float = Field(120.0, ge=0.0, le=1000.0, description="open both inlets above")

    @field_validator("table", mode="before")
    @classmethod
    def _table_name(cls, value: object) -> object:
        # `--set controller.bangbang.table=4.4` reads 4.4 as a TOML number: the table's name is meant.
        if isinstance(value, int | float) and not isinstance(value, bool):
            return f"{value:g}"
        return value

    @model_validator(mode="after")
    def _ordered(self) -> BangBangConfig:
        lv = [self.a_mbar, self.b_mbar, self.c_mbar, self.d_mbar, self.e_mbar, self.f_mbar]
        if any(x > y for x, y in zip(lv, lv[1:], strict=False)) or self.c_mbar >= self.d_mbar:
            raise ValueError(
                "controller.bangbang levels must satisfy a <= b <= c < d <= e <= f (mbar), got "
                + ", ".join(f"{k}={v:g}" for k, v in zip("abcdef", lv, strict=True))
            )
        return self


class ControllerConfig(_Section):
    ps_mode: Literal["constant", "calculated", "online"] = Field(
        "constant", description="stiffness parameter mode (SPEC section 8)"
    )
    ps_nm: float = Field(20.0, ge=1.0, le=60.0, description="constant stiffness parameter (Nm)")
    ps_min_nm: float = Field(6.0, ge=0.0, le=60.0, description="online p_s lower clamp (Nm)")
    ps_max_nm: float = Field(40.0, ge=1.0, le=80.0, description="online p_s upper clamp (Nm)")
    kp: float = Field(400.0, ge=0.0, le=10000.0, description="proportional gain (1/s^2)")
    kd: float = Field(40.0, ge=0.0, le=500.0, description="derivative gain (1/s)")
    ki: float = Field(0.0, ge=0.0, le=50000.0, description="integral gain (1/s^3)")
    sample_time_s: float = Field(0.002, ge=0.001, le=0.01, description="controller period (s)")
    pressure_max_bar: float = Field(
        3.0, ge=0.5, le=3.5,
        description="desired gauge pressure clamp (bar); 3.0 = 4 bar abs; up to the thesis's 3.5 bar "
                    "design range offline (L1390), the rig refuses a clamp within 0.5 bar of its 4.5 bar abs trip",
    )
    velocity_cutoff_hz: float = Field(
        10.0, ge=0.5, le=100.0, description="velocity low-pass cut-off (Hz), non-ideal sensors"
    )
    velocity_filter: bool = Field(
        True, description="low-pass the differentiated encoder angle (4.6-4.9); false: the raw first "
                          "difference of the first rig experiment (Figure 4.15)"
    )
    bangbang: BangBangConfig = Field(default_factory=BangBangConfig)

    @model_validator(mode="after")
    def _ps_clamp_ordered(self) -> ControllerConfig:
        if self.ps_min_nm >= self.ps_max_nm:
            raise ValueError(
                f"controller.ps_min_nm ({self.ps_min_nm:g}) must be below "
                f"controller.ps_max_nm ({self.ps_max_nm:g})"
            )
        return self


class DiscConfig(_Section):
    name: str = Field(..., min_length=1, max_length=40)
    mass_kg: float = Field(..., ge=0.0, le=10.0)
    mounted: bool = True


def _default_discs() -> list[DiscConfig]:
    # The lab's colour-marked dumbbell discs, centering rings and bolt (§2.2.3); they sum to
    # the thesis's m1 = 5.327 kg.
    items = [
        ("red disc A", 1.250), ("red disc B", 1.250),
        ("blue disc A", 0.750), ("blue disc B", 0.750),
        ("yellow disc A", 0.500), ("yellow disc B", 0.500),
        ("centering rings (4)", 0.180), ("bolt and nuts", 0.147),
    ]
    return [DiscConfig(name=n, mass_kg=m) for n, m in items]


class PendulumConfig(_Section):
    m1_kg: float = Field(5.327, ge=0.0, le=20.0, description="point mass at the link end (kg)")
    l1_m: float = Field(0.40, ge=0.05, le=1.0, description="distance of m1 to the pivot (m)")
    m2_kg: float = Field(1.483, ge=0.0, le=10.0, description="link mass (kg)")
    l2_m: float = Field(0.45, ge=0.05, le=1.0, description="link length (m)")
    i2_kgm2: float = Field(0.0362, ge=0.0, le=1.0, description="link inertia about its CoG")
    alpha: float = Field(0.769, ge=0.0, le=1.0, description="link CoG at alpha*l2")
    friction_nms: float = Field(0.0, ge=0.0, le=5.0, description="viscous friction (Nm s/rad)")
    inverted: bool = Field(False, description="inverted pendulum (gravity destabilises)")
    discs: list[DiscConfig] = Field(default_factory=_default_discs, max_length=32)
    other_masses_kg: float = Field(0.0, ge=0.0, le=10.0, description="extra mass at l1 (kg)")


class JointConfig(_Section):
    b_mm: float = Field(40.0, ge=10.0, le=100.0, description="base point offset b_i (mm)")
    lb_mm: float = Field(350.0, ge=100.0, le=600.0, description="pivot height l_b (mm)")
    d_mm: float = Field(30.0, ge=10.0, le=80.0, description="leverage arm d_i (mm)")
    alpha_deg: float = Field(60.0, ge=10.0, le=85.0, description="leverage angle alpha_i (deg)")
    eps_c_pct: float = Field(19.0, ge=5.0, le=35.0, description="contraction at theta = 0 (%)")


class MuscleConfig(_Section):
    l0_mm: float = Field(110.0, ge=50.0, le=300.0, description="muscle full length l0 (mm)")
    force_scale: float = Field(
        1.0, ge=0.5, le=1.5, description="the muscle's force function over the fit of Table 2.1 (plant and model)"
    )
    volume_scale: float = Field(
        1.0, ge=0.5, le=1.5,
        description="the muscle's enclosed volume over the fit of Table 2.2 (plant and model; the fit's offset "
                    "is a constant volume, model.pneumatics.dead_volume_ml)",
    )


class PneumaticsConfig(_Section):
    polytropic_n: float = Field(1.4, ge=1.0, le=1.4, description="polytropic exponent")
    dead_volume_ml: float = Field(0.0, ge=0.0, le=50.0, description="fittings and tubing (ml)")
    valve_c: float = Field(
        25.0, ge=1.0, le=200.0, description="ISO 6358 conductance per valve (Std.l/min/bar)"
    )
    valve_b: float = Field(0.30, ge=0.05, le=0.6, description="ISO 6358 critical pressure ratio")
    supply_bar_abs: float = Field(7.0, ge=2.0, le=10.0, description="supply pressure (bar abs)")
    atm_bar_abs: float = Field(1.0, ge=0.8, le=1.1, description="atmospheric pressure (bar abs)")
    exhaust_silencer_c: float | None = Field(
        None, ge=1.0, le=2000.0,
        description="ISO 6358 conductance of the silencer in series with each muscle's exhausts "
                    "(Std.l/min/bar, L742-747); none = no silencer",
    )
    exhaust_valves_per_muscle: int = Field(
        4, ge=2, le=16, multiple_of=2,
        description="outlet valves per muscle, half on each exhaust signal (the thesis's 2 signals x 2 valves)",
    )
    valve_delay_s: float = Field(0.001, ge=0.0, le=0.005, description="valve switching delay (s)")
    valve_c_scale: list[Annotated[float, Field(ge=0.0, le=2.0)]] = Field(
        default_factory=lambda: [1.0] * 8, min_length=8, max_length=8,
        description="per valve signal (m1 inlet a, inlet b, exhaust a, exhaust b, then m2): conductance / valve_c, "
                    "0-2 (a weak or partly blocked valve < 1)",
    )
    leak_c: list[Annotated[float, Field(ge=0.0, le=20.0)]] = Field(
        default_factory=lambda: [0.0, 0.0], min_length=2, max_length=2,
        description="leak per muscle to the atmosphere, ISO 6358 conductance 0-20 (Std.l/min/bar)",
    )


class ModelConfig(_Section):
    pendulum: PendulumConfig = Field(default_factory=PendulumConfig)
    joint: JointConfig = Field(default_factory=JointConfig)
    muscle: MuscleConfig = Field(default_factory=MuscleConfig)
    pneumatics: PneumaticsConfig = Field(default_factory=PneumaticsConfig)


class SensorsConfig(_Section):
    ideal: bool = Field(
        True, description="true angle, velocity and pressures (thesis simulation); false: the encoder's "
                          "quantised angle and the pressure readings of the keys below"
    )
    encoder_counts_per_rev: int = Field(4096, ge=256, le=1_048_576)
    encoder_index: bool = Field(
        False, description="simulated rig: the encoder's index pulse resets the count to its absolute value "
                           "at the reference angle (0 deg), so a miscount lasts until the next crossing",
    )
    pressure_noise_mbar: float = Field(
        0.0, ge=0.0, le=200.0, description="white noise on each pressure reading, standard deviation (mbar)"
    )
    pressure_accuracy_mbar: float = Field(
        0.0, ge=0.0, le=200.0,
        description="each pressure sensor's fixed error, drawn once per run within +-this (mbar)",
    )
    adc_bits: int | None = Field(
        None, ge=8, le=24, description="the card's converter resolution over the pressure channels' range; none = ideal"
    )
    noise_seed: int = Field(0, ge=0, le=2**31 - 1, description="offline simulation: seed of the sensor noise and offsets")


class DeviationConfig(_Section):
    """Fractional errors of the controller's model against the plant (§3.4.1, §4.2.1.1)."""

    inertia: float = Field(0.0, ge=-0.5, le=0.5, description="error on D")
    cog: float = Field(0.0, ge=-0.5, le=0.5, description="error on the centres of gravity")
    mass: float = Field(0.0, ge=-0.5, le=0.5, description="error on the masses")
    force: float = Field(0.0, ge=-0.5, le=0.5, description="error on the muscle force function")
    ps: float = Field(0.0, ge=-0.5, le=0.5, description="error on the online stiffness parameter p_s (Figure 4.14)")


class ExperimentConfig(_Section):
    trajectory: TrajectoryConfig = Field(default_factory=TrajectoryConfig)
    run: RunConfig = Field(default_factory=RunConfig)
    loop: LoopConfig = Field(default_factory=LoopConfig)
    energy: EnergyConfig = Field(default_factory=EnergyConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    model: ModelConfig = Field(default_factory=ModelConfig)
    sensors: SensorsConfig = Field(default_factory=SensorsConfig)
    deviation: DeviationConfig = Field(default_factory=DeviationConfig)

    @model_validator(mode="after")
    def _cross_checks(self) -> ExperimentConfig:
        if self.energy.start_s >= self.run.duration_s:
            raise ValueError(
                f"energy.start_s ({self.energy.start_s:g} s) must be below "
                f"run.duration_s ({self.run.duration_s:g} s)"
            )
        if self.model.pneumatics.valve_delay_s >= self.controller.sample_time_s:
            raise ValueError(
                f"model.pneumatics.valve_delay_s ({self.model.pneumatics.valve_delay_s:g} s) "
                f"must be below controller.sample_time_s ({self.controller.sample_time_s:g} s)"
            )
        ratio = self.controller.sample_time_s / PLANT_STEP_S
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"controller.sample_time_s ({self.controller.sample_time_s:g} s) must be a "
                f"multiple of the plant step {PLANT_STEP_S * 1e6:g} us"
            )
        return self


PLANT_STEP_S = 50e-6  # SPEC §6: RK4 step


class ConfigError(ValueError):
    """A configuration problem, phrased as `key = value: what is allowed`."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("; ".join(problems))


class FieldRange(NamedTuple):
    description: str
    ge: float | None
    le: float | None


def _schema_field(loc: str | tuple[Any, ...]) -> Any:
    """The pydantic FieldInfo of a config key (dotted or a validation error's loc), or None."""
    model: Any = ExperimentConfig
    info = None
    for part in loc.split(".") if isinstance(loc, str) else loc:
        if not isinstance(part, str) or not hasattr(model, "model_fields"):
            return None
        info = model.model_fields.get(part)
        if info is None:
            return None
        model = info.annotation
    return info


def field_choices(dotted: str) -> tuple[str, ...]:
    """The allowed values of a config key that takes one of a fixed set (a Literal), from the schema."""
    info = _schema_field(dotted)
    if info is None or get_origin(info.annotation) is not Literal:
        raise KeyError(f"{dotted} is not a config key with a fixed set of values")
    return get_args(info.annotation)


def field_range(loc: str | tuple[Any, ...]) -> FieldRange | None:
    """Description and bounds of a config key (dotted or a validation error's loc), from the
    schema; None when loc names no field."""
    info = _schema_field(loc)
    if info is None:
        return None
    lo = hi = None
    for meta in info.metadata:
        lo = getattr(meta, "ge", lo)
        hi = getattr(meta, "le", hi)
    return FieldRange(info.description or "", lo, hi)


def schema_field(dotted: str, default: Any = ...) -> Any:
    """A pydantic Field with the bounds and description of a config key, for request bodies and
    forms that take one key on its own (their range is the config's, never a copy)."""
    rng = field_range(dotted)
    if rng is None:
        raise KeyError(dotted)
    return Field(default, ge=rng.ge, le=rng.le, description=rng.description)


def _field_range(loc: tuple[Any, ...]) -> str:
    rng = field_range(loc)
    if rng is None or (rng.ge is None and rng.le is None):
        return ""
    return f"allowed range [{'-inf' if rng.ge is None else rng.ge:g}, {'inf' if rng.le is None else rng.le:g}]"


def describe_validation_error(exc: ValidationError) -> list[str]:
    problems = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        key = ".".join(str(p) for p in loc)
        if err["type"] == "extra_forbidden":
            problems.append(f"unknown key '{key}'")
            continue
        msg = err["msg"].removeprefix("Value error, ")
        rng = _field_range(loc)
        value = err.get("input")
        shown = "" if isinstance(value, dict) else f" = {value!r}"
        prefix = f"{key}{shown}: " if key else ""
        problems.append(f"{prefix}{msg}" + (f" ({rng})" if rng else ""))
    return problems


def deep_merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


# What parsing TOML can raise: TOMLDecodeError (a ValueError), and, as the parser recurses once
# per nesting level, RecursionError or MemoryError on a document nested deeply enough.
TOML_ERRORS = (ValueError, RecursionError, MemoryError)


def toml_problem(exc: BaseException) -> str:
    """Why a TOML file could not be read (OSError) or parsed (TOML_ERRORS), in a few words."""
    if isinstance(exc, OSError):
        return exc.strerror or str(exc)
    if isinstance(exc, UnicodeDecodeError):
        return f"not UTF-8 text ({exc})"
    if isinstance(exc, RecursionError):
        return f"not valid TOML: nested too deeply ({exc})"
    return f"not valid TOML: {str(exc) or type(exc).__name__}"


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """`text` as a TOML document, or ConfigError "<source>: <why>"."""
    try:
        return tomllib.loads(text)
    except TOML_ERRORS as exc:
        raise ConfigError([f"{source}: {toml_problem(exc)}"]) from None


def read_toml_text(path: Path, source: str) -> str:
    """A TOML file's text (UTF-8, as TOML requires), or ConfigError "<source>: <why>"."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError([f"{source}: {toml_problem(exc)}"]) from None


def parse_set(assignment: str) -> dict[str, Any]:
    """`a.b.c=value` → {"a": {"b": {"c": value}}}; the value is read as TOML, else as text."""
    key, sep, raw = assignment.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError([f"--set '{assignment}': expected dotted.key=value"])
    raw = raw.strip()
    try:
        value: Any = tomllib.loads(f"v = {raw}")["v"]
    except TOML_ERRORS:
        value = raw
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError([f"{key} = {raw}: must be a finite number"])
    return nest(key, value)


def nest(dotted_key: str, value: Any) -> dict[str, Any]:
    """`("a.b.c", v)` → {"a": {"b": {"c": v}}}: a partial config from one dotted key."""
    tree: dict[str, Any] = {}
    node = tree
    parts = dotted_key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return tree


def build_config(
    base: dict[str, Any] | None = None, overrides: list[dict[str, Any]] | None = None
) -> ExperimentConfig:
    data: dict[str, Any] = dict(base or {})
    for update in overrides or []:
        data = deep_merge(data, update)
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(describe_validation_error(exc)) from None


def load_config(
    toml_text: str | None = None, sets: list[str] | None = None, source: str = "config file"
) -> ExperimentConfig:
    """`source` names the text in a ConfigError (e.g. "--config FILE")."""
    base = parse_toml(toml_text, source) if toml_text is not None else {}
    return build_config(base, [parse_set(s) for s in sets or []])


def with_updates(config: ExperimentConfig, update: dict[str, Any]) -> ExperimentConfig:
    """A new config with a partial nested update applied; the original is left untouched."""
    return build_config(config.model_dump(), [update])
