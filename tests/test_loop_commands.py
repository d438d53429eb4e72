"""The loop's commands are declared once (control_core/runtime/commands.py): the declaration matches
ControlLoop's methods, the LoopHandle interface and both hosts take it, the loop process's
dispatch checks arguments against it before the loop is touched, and a command added by
declaration only (a toy loop class, tests/support/toy_loop.py) reaches the loop's method through
the real loop process."""
from __future__ import annotations

import inspect
import os

import numpy as np
import pytest
from support.toy_loop import ECHO, ToyLoop

from control_core.runtime import commands
from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.runtime.loop import ControlLoop, StateError
from control_core.runtime.states import STATES
from control_core.model.statics import Payload
from server.loop_host.handle import LoopHandle, ThreadedLoop
from server.loop_host.commands import LOOP_COMMANDS, CommandProxies, dispatch
from server.loop_host.process import LoopProcess

CFG = load_config()
BUILT_IN = commands.BUILT_IN


@pytest.mark.parametrize("name", BUILT_IN)
def test_each_declared_command_is_a_loop_method_with_the_declared_arguments(name):
    cmd = commands.command(name)
    params = list(inspect.signature(getattr(ControlLoop, name)).parameters.values())[1:]
    assert [p.name for p in params] == list(cmd.arg_names)
    for p, a in zip(params, cmd.args):
        want = inspect.Parameter.empty if a.required else a.default
        assert p.default == want, f"{name}({p.name}) default {p.default!r}, declared {a.default!r}"


@pytest.mark.parametrize("name", BUILT_IN)
def test_the_handle_and_both_hosts_take_each_declared_command(name):
    cmd = commands.command(name)
    assert name in vars(LoopHandle) and name in LOOP_COMMANDS
    declared = [p.name for p in inspect.signature(getattr(LoopHandle, name)).parameters.values()][1:]
    assert declared == list(cmd.arg_names)
    for host in (ThreadedLoop, LoopProcess):
        got = inspect.signature(getattr(host, name)).parameters
        assert list(got)[1:] == list(cmd.arg_names), f"{host.__name__}.{name}"


def test_the_declared_states_agree_with_the_loops_own_checks_when_idle():
    """A command declared for states other than idle is refused by the loop when idle."""
    loop = ControlLoop(CFG, SimulatorDriver(CFG, plant="ideal"), Payload())
    assert loop.state == "idle"
    sample = {"pose": np.zeros(6), "source": None}
    # The built-in commands (a loop class of one's own may have declared more: tests/support/nod.py).
    refused = [c for c in commands.COMMANDS.values()
               if c.states is not None and "idle" not in c.states and c.name in commands.BUILT_IN]
    assert {c.name for c in refused} >= {"reset", "stream_start", "stream_accept", "stream_stop", "stream_target"}
    for cmd in refused:
        kwargs = {a.name: sample.get(a.name, a.default) for a in cmd.args if a.name in sample or not a.required}
        if cmd.name == "stream_target":
            kwargs["source"] = ""
        with pytest.raises(StateError):
            dispatch(loop, cmd.name, kwargs)
    assert all(s in STATES for c in commands.COMMANDS.values() for s in (c.states or ()))


def test_dispatch_refuses_an_unknown_command_and_bad_arguments_before_the_loop():
    loop = ControlLoop(CFG, SimulatorDriver(CFG, plant="ideal"), Payload())
    before = loop.thresholds()
    with pytest.raises(ValueError, match="unknown loop command 'close'"):
        dispatch(loop, "close", {})
    with pytest.raises(ValueError, match="argument 'cond_halt' must be Real \\| None, got str 'high'"):
        dispatch(loop, "set_thresholds", {"cond_halt": "high", "cond_rate_warn": 0.5})
    with pytest.raises(ValueError, match="unknown argument\\(s\\) 'cond'"):
        dispatch(loop, "set_thresholds", {"cond": 900.0})
    with pytest.raises(ValueError, match="argument 'pose' is required"):
        dispatch(loop, "move", {"speed_scale": 0.5})
    assert loop.thresholds() == before, "a refused command changed the loop"
    # The loop's own checks (and messages) stay in force behind the declaration's.
    with pytest.raises(ValueError, match="cond_halt must be a finite number > 1.0"):
        dispatch(loop, "set_thresholds", {"cond_halt": -1.0})
    dispatch(loop, "set_thresholds", {"cond_halt": 900.0})
    assert loop.thresholds()["cond_halt"] == 900.0


def test_a_declaration_that_contradicts_another_or_names_no_state_is_refused():
    with pytest.raises(ValueError, match="declared already"):
        commands.register(commands.Command("reset", (commands.Arg("hard", (bool,), False),)))
    with pytest.raises(ValueError, match="unknown states"):
        commands.Command("dance", (), ("dancing",))


def test_a_command_declared_after_a_host_class_is_made_is_proxied_all_the_same():
    class Recorder(CommandProxies):
        def __init__(self):
            self.sent = []

        def _command(self, name, kwargs, timeout):
            self.sent.append((name, kwargs, timeout))
            return "answered"

    late = commands.Command("late_probe", (commands.Arg("level", (int,), 1),), reply_within_s=0.5)
    commands.register(late)
    try:
        host = Recorder()
        assert "late_probe" not in vars(Recorder)
        assert host.late_probe(level=3) == "answered" and host.stream_stop() == "answered"
        assert host.sent == [("late_probe", {"level": 3}, 0.5), ("stream_stop", {}, None)]
        with pytest.raises(AttributeError):
            host.not_a_command()
    finally:
        del commands.COMMANDS["late_probe"]


def test_a_loop_process_refuses_a_loop_class_that_is_not_a_control_loop():
    with pytest.raises(ValueError, match="loop_class must be a subclass of control_core.runtime.loop.ControlLoop, got"):
        LoopProcess(CFG, {"kind": "simulator", "plant": "ideal"}, loop_class=dict)


@pytest.mark.slow
@pytest.mark.realtime
def test_a_command_declared_only_reaches_the_toy_loop_through_the_loop_process():
    lp = LoopProcess(CFG, {"kind": "simulator", "plant": "ideal", "seed": 1}, speed=10, loop_class=ToyLoop)
    try:
        # Nothing of the toy's command is written in the server: the host's method is the generic
        # proxy (made with the class, or reached by name when declared after it).
        assert getattr(lp, ECHO.name).__module__ == "server.loop_host.commands"
        got = lp.echo_scaled(1.5, times=3)
        assert got["product"] == 4.5 and got["state"] == "idle" and got["calls"] == 1
        assert got["pid"] == lp.pid != os.getpid(), "the command did not run in the loop process"
        assert lp.echo_scaled(value=2)["product"] == 4 and lp.echo_scaled(2)["calls"] == 3
        with pytest.raises(ValueError, match="argument 'value' must be Real, got str"):
            lp.echo_scaled("two")
        with pytest.raises(TypeError):
            lp.echo_scaled(1.0, 2, 3)
        # The built-in commands still work on the toy loop.
        lp.set_thresholds(cond_halt=800.0)
        assert lp.thresholds()["cond_halt"] == 800.0
        with pytest.raises(StateError):
            lp.reset()
    finally:
        lp.close()
