"""Configuration: DESIGN.md keys, SPEC defaults, TOML, --set, and errors that name key and range."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppam_core.config import ConfigError, ExperimentConfig, load_config, nest, parse_set, with_updates

DESIGN_KEYS = [
    "trajectory.kind", "trajectory.amplitude_deg", "trajectory.offset_deg", "trajectory.frequency_hz",
    "trajectory.frequency_end_hz", "trajectory.sweep_s", "run.duration_s", "energy.start_s",
    "controller.ps_mode", "controller.ps_nm", "controller.kp", "controller.kd", "controller.ki",
    "controller.sample_time_s", "model.pendulum.m1_kg", "model.pendulum.l1_m", "model.pendulum.m2_kg",
    "model.pendulum.l2_m", "model.pendulum.i2_kgm2", "model.pendulum.alpha", "model.joint.b_mm",
    "model.joint.lb_mm", "model.joint.d_mm", "model.joint.alpha_deg", "model.joint.eps_c_pct",
    "model.muscle.l0_mm", "model.pneumatics.polytropic_n", "model.pneumatics.dead_volume_ml",
    "model.pneumatics.valve_c", "model.pneumatics.valve_b", "model.pneumatics.supply_bar_abs",
    "model.pneumatics.atm_bar_abs", "model.pneumatics.valve_delay_s", "sensors.ideal",
    "deviation.inertia", "deviation.cog", "deviation.mass", "deviation.force",
]


@pytest.mark.parametrize("key", DESIGN_KEYS)
def test_every_design_key_exists(key):
    node = ExperimentConfig().model_dump()
    for part in key.split("."):
        node = node[part]


def test_spec_defaults():
    cfg = ExperimentConfig()
    assert (cfg.controller.kp, cfg.controller.kd, cfg.controller.ki) == (400.0, 40.0, 0.0)
    assert cfg.controller.sample_time_s == 0.002
    assert cfg.model.pneumatics.valve_delay_s == 0.001
    assert cfg.model.pneumatics.valve_c == 25.0 and cfg.model.pneumatics.valve_b == 0.30
    assert cfg.model.pneumatics.supply_bar_abs == 7.0 and cfg.model.pneumatics.polytropic_n == 1.4
    assert cfg.energy.start_s == 2.0
    assert cfg.controller.bangbang.table == "4.1"


def test_toml_file_and_set_overrides_combine():
    cfg = load_config('[trajectory]\nfrequency_hz = 1.5\n[controller]\nps_nm = 12\n', ["controller.ps_nm=14.5"])
    assert cfg.trajectory.frequency_hz == 1.5
    assert cfg.controller.ps_nm == 14.5


def test_unknown_key_is_refused_by_name():
    with pytest.raises(ConfigError, match=r"unknown key 'controller.kq'"):
        load_config(sets=["controller.kq=3"])


def test_out_of_range_value_names_key_and_range():
    with pytest.raises(ConfigError) as exc:
        load_config(sets=["trajectory.frequency_hz=9"])
    message = str(exc.value)
    assert "trajectory.frequency_hz" in message and "[0.1, 4]" in message


def test_wrong_type_names_key():
    with pytest.raises(ConfigError, match="controller.ps_mode"):
        load_config(sets=["controller.ps_mode='stiff'"])


def test_cross_field_rules_name_both_keys():
    with pytest.raises(ConfigError, match="energy.start_s.*run.duration_s"):
        load_config(sets=["run.duration_s=1", "energy.start_s=2"])
    with pytest.raises(ConfigError, match="controller.bangbang"):
        load_config(sets=["controller.bangbang.table='custom'", "controller.bangbang.d_mbar=-10"])


def test_trajectory_must_stay_in_the_muscles_range():
    with pytest.raises(ConfigError, match=r"offset_deg \+ trajectory.amplitude_deg"):
        load_config(sets=["trajectory.amplitude_deg=20", "trajectory.offset_deg=15"])


def test_rejected_update_leaves_the_original_untouched():
    cfg = load_config()
    with pytest.raises(ConfigError):
        with_updates(cfg, {"controller": {"kp": 100.0, "kd": -1.0}})
    assert cfg.controller.kp == 400.0


def test_malformed_set_is_refused():
    for bad in ("controller.kp", "=3", "a..b=1"):
        with pytest.raises(ConfigError, match="dotted.key=value"):
            parse_set(bad)


@given(value=st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6))
def test_set_either_applies_in_range_or_names_the_range(value):
    try:
        cfg = load_config(sets=[f"controller.kd={value!r}"])
    except ConfigError as exc:
        assert not 0.0 <= value <= 500.0
        assert "controller.kd" in str(exc) and "[0, 500]" in str(exc)
    else:
        assert 0.0 <= value <= 500.0 and cfg.controller.kd == pytest.approx(value)


@given(key=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12))
def test_set_of_any_unknown_controller_key_is_refused(key):
    if key in ExperimentConfig().controller.model_dump():
        return
    with pytest.raises(ConfigError, match=f"unknown key 'controller.{key}'"):
        load_config(sets=[f"controller.{key}=1"])


# -- every field bounded; hypothesis over whole partial documents, TOML round trip, the CLI's --set ------------
def _leaf_fields(model=ExperimentConfig, prefix=""):
    """(dotted key, FieldInfo, annotation) of every leaf field, discs' items included."""
    import typing

    from pydantic import BaseModel

    for name, info in model.model_fields.items():
        ann = info.annotation
        args = typing.get_args(ann)
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _leaf_fields(ann, f"{prefix}{name}.")
        elif typing.get_origin(ann) is list:
            yield f"{prefix}{name}", info, ann
            if args and isinstance(args[0], type) and issubclass(args[0], BaseModel):
                yield from _leaf_fields(args[0], f"{prefix}{name}[].")
        else:
            yield f"{prefix}{name}", info, ann


def _bounds(info):
    lo = hi = max_len = None
    for meta in info.metadata:
        lo = getattr(meta, "ge", lo)
        hi = getattr(meta, "le", hi)
        max_len = getattr(meta, "max_length", max_len)
    return lo, hi, max_len


def test_every_numeric_field_has_a_physical_range_and_every_text_or_list_a_length():
    import typing

    unbounded = []
    for key, info, ann in _leaf_fields():
        kinds = set(typing.get_args(ann)) | {ann}
        lo, hi, max_len = _bounds(info)
        if kinds & {int, float} and (lo is None or hi is None):
            unbounded.append(key)
        if (str in kinds or typing.get_origin(ann) is list) and max_len is None:
            unbounded.append(key)
    assert unbounded == []


NUMERIC = {key: _bounds(info)[:2] for key, info, ann in _leaf_fields()
           if ann in (float, int, float | None) and "[]" not in key}


def _names(problem: str, key: str) -> bool:
    """A problem names `key` itself, or (a cross-field rule) its section and its field."""
    section, _, field = key.rpartition(".")
    return key in problem or (section in problem and field.split("_")[0] in problem)



json_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6), st.booleans(),
                        st.none(), st.text(max_size=8), st.lists(st.integers(), max_size=2))


@settings(deadline=None)  # no wall-clock limit on a loaded machine
@given(items=st.lists(st.tuples(st.sampled_from(sorted(NUMERIC)), json_values), min_size=1, max_size=4))
def test_any_partial_document_is_applied_whole_or_refused_naming_its_keys(items):
    from ppam_core.config import build_config, deep_merge

    doc: dict = {}
    for key, value in items:
        doc = deep_merge(doc, nest(key, value))
    try:
        cfg = build_config(doc)
    except ConfigError as exc:
        named = [p for p in exc.problems if any(_names(p, k) for k, _ in items)]
        assert named, exc.problems  # each refusal names a key the document set (or a rule naming it)
        return
    dumped = cfg.model_dump()
    for key, (lo, hi) in NUMERIC.items():
        node = dumped
        for part in key.split("."):
            node = node[part]
        if node is not None:
            assert lo <= node <= hi, (key, node)


@given(amplitude=st.floats(0, 15), frequency=st.floats(0.1, 4), kp=st.floats(0, 10000), ideal=st.booleans(),
       kind=st.sampled_from(["sine", "chirp"]), duration=st.floats(2.5, 600), supply=st.floats(2, 10))
def test_valid_configs_survive_the_toml_round_trip(amplitude, frequency, kp, ideal, kind, duration, supply):
    from ppam_core.config import build_config
    from server.runs.export import config_toml

    cfg = build_config({"trajectory": {"amplitude_deg": amplitude, "frequency_hz": frequency, "kind": kind},
                        "controller": {"kp": kp}, "sensors": {"ideal": ideal}, "run": {"duration_s": duration},
                        "model": {"pneumatics": {"supply_bar_abs": supply}}})
    assert load_config(config_toml(cfg)) == cfg


@settings(deadline=None)  # the first example imports the CLI: no wall-clock limit on a loaded machine
@given(key=st.sampled_from(sorted(NUMERIC)), value=st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_cli_set_through_the_parser_applies_or_names_key_and_range(key, value):
    import contextlib
    import io

    from server.cli.main import _config, build_parser, main

    args = build_parser().parse_args(["stiffness", "--set", f"{key}={value!r}"])
    lo, hi = NUMERIC[key]
    try:
        cfg = _config(args)
    except ConfigError as exc:
        assert any(_names(p, key) for p in exc.problems), exc.problems
        if not lo <= value <= hi:  # out of range: the message gives the range, and the CLI exits 2
            assert any(f"[{lo:g}, {hi:g}]" in p for p in exc.problems), exc.problems
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                assert main(["stiffness", "--set", f"{key}={value!r}"]) == 2
            assert f"configuration error: {key}" in err.getvalue()
        return
    node = cfg.model_dump()
    for part in key.split("."):
        node = node[part]
    assert lo <= value <= hi and node == pytest.approx(value)


@given(text=st.text(max_size=30))
def test_cli_set_of_any_text_is_a_config_or_a_config_error(text):
    try:
        load_config(sets=[text])
    except ConfigError:
        pass
