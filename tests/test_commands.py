"""The rig commands' one declaration (server/control/commands.py) matches what runs them: each
names a RigService method whose parameters are its arguments, in order, with the same defaults;
RigClient has a method for each, which binds its arguments like a call would."""

from __future__ import annotations

import inspect

import pytest

from server.control.commands import BY_NAME, COMMANDS, bind
from server.control.rig_client import RigClient
from server.control.rig_service import RigService


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: c.name)
def test_each_command_is_a_rig_service_method_with_the_declared_arguments(cmd) -> None:
    method = getattr(RigService, cmd.name)
    params = [p for p in inspect.signature(method).parameters.values() if p.name != "self"]
    positional = [p.name for p in params if p.kind is p.POSITIONAL_OR_KEYWORD and p.name != "timeout"]
    assert tuple(positional[:len(cmd.args)]) == cmd.args
    for name, default in cmd.defaults:
        assert inspect.signature(method).parameters[name].default == default, name
    takes_more = any(p.kind is p.VAR_KEYWORD for p in params) or len(positional) > len(cmd.args)
    assert cmd.extra_kwargs == takes_more or not cmd.extra_kwargs
    assert callable(getattr(RigClient, cmd.name)) and cmd.name in (getattr(RigClient, cmd.name).__doc__ or "")


def test_arguments_bind_like_a_call() -> None:
    assert bind(BY_NAME["valve_test"], (1, "inlet_a"), {"pulses": 3}) == {"muscle": 1, "signal": "inlet_a", "pulses": 3}
    assert bind(BY_NAME["estop"], (), {}) == {"source": "operator"}
    assert bind(BY_NAME["calibration_point"], (2.5,), {}) == {"p_bar_abs": 2.5, "samples": 50}
    with pytest.raises(TypeError, match="missing required arguments: ki"):
        bind(BY_NAME["set_gains"], (1.0, 2.0), {})
    with pytest.raises(TypeError, match="unexpected keyword argument 'muscle'"):
        bind(BY_NAME["reset"], (), {"muscle": 1})
    with pytest.raises(TypeError, match="takes 1 positional"):
        bind(BY_NAME["start_series"], ({}, 2), {})
