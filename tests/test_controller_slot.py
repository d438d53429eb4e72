"""The slot of the loop's one active controller, on its own: a mode command activates its
controller and fires its event; a stream takes over the hold's path and hands it back on stop;
a refused command changes nothing (no controller, no session, no state)."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.runtime.controllers import MoveController, ParkController, StreamController
from control_core.runtime.latch import HaltLatch
from control_core.runtime.slot import ControllerSlot
from control_core.runtime.states import StateError
from support.controllers import NEUTRAL, PARK, Follower, make_ctx


def make_slot(pose=PARK):
    ctx = make_ctx("idle", pose)
    return ctx, ControllerSlot(ctx, HaltLatch(ctx.sm))


def test_engage_then_stream_then_stop_hands_the_path_between_controllers():
    ctx, slot = make_slot()
    slot.start_motion("engage", NEUTRAL, 1.0, "to the neutral pose", 0, None, None)
    assert isinstance(slot.active, MoveController) and ctx.sm.state == "moving"
    engage = slot.session
    assert engage.kind == "engage"
    follower = Follower(PARK)
    for _ in range(3000):
        follower.step(slot.active, ctx)
        if ctx.sm.state == "holding":
            break
    assert ctx.sm.state == "holding"
    path = slot.active.path
    slot.start_stream("computed_force", None, None, None, 1, None, None)
    assert isinstance(slot.active, StreamController) and slot.active.path is path
    assert ctx.sm.state == "streaming" and slot.session.kind == "stream" and slot.session != engage
    slot.stop_stream(2)
    assert isinstance(slot.active, MoveController) and slot.active.path is path
    assert ctx.sm.state == "holding" and slot.session.kind == "stream"
    assert slot.motion_status()["kind"] == "hold" and slot.motion_status()["session"] == slot.session.id


def test_a_refused_command_changes_nothing():
    ctx, slot = make_slot()
    with pytest.raises(ValueError, match="outside the on-line envelope"):
        slot.start_motion("move", NEUTRAL + np.array([0, 0, 500.0, 0, 0, 0]), 1.0, "x", 0, None, None)
    with pytest.raises(ValueError, match="speed_scale"):
        slot.start_motion("move", NEUTRAL, 1.5, "x", 0, None, None)
    with pytest.raises(StateError, match="streaming starts from holding; the console is idle"):
        slot.start_stream("computed_force", None, None, None, 0, None, None)
    with pytest.raises(StateError, match="no stream to stop"):
        slot.stop_stream(0)
    assert slot.active is None and slot.session is None and ctx.sm.state == "idle"


def test_a_park_just_after_a_reset_waits_for_the_pose_estimate():
    ctx, slot = make_slot(NEUTRAL)
    ctx.estimator.known = False
    slot.start_motion("park", PARK, 1.0, "to the park pose", 0, None, None)
    assert slot.active is None and slot.pending is not None and ctx.sm.state == "parking"
    ctx.estimator.known = True
    slot.activate_pending(1, None, None)
    assert isinstance(slot.active, ParkController) and slot.pending is None
