"""The move controller on its own: moving → holding (MOVE_SETTLED once settled at the target),
then holding there; its kind and label follow the state."""
from __future__ import annotations

import numpy as np

from control_core.runtime.controllers import MoveController
from control_core.runtime.states import Event
from support.controllers import NEUTRAL, PARK, Follower, make_ctx, path_and_law


def test_move_settles_into_holding_and_keeps_driving_the_valves():
    ctx = make_ctx("idle", PARK)
    ctx.sm.fire(Event.MOVE)
    path, law, tau = path_and_law(ctx, PARK, NEUTRAL)
    move = MoveController(ctx, path, law, tau, "to the neutral pose")
    assert move.status()["kind"] == "move" and move.status()["label"] == "to the neutral pose"
    follower = Follower(PARK)
    for _ in range(3000):
        cmd, _ = follower.step(move)
        assert cmd.fault is None and not cmd.finished
        if ctx.sm.state == "holding":
            break
    assert ctx.sm.state == "holding"
    assert np.allclose(cmd.pose_cmd, NEUTRAL, atol=1e-6)
    status = move.status()
    assert status["kind"] == "hold" and status["label"] == "holding" and status["seconds_left"] == 0.0
    for _ in range(10):                      # holding: closed loop at the target, still active
        cmd, _ = follower.step(move)
        assert ctx.sm.state == "holding" and not cmd.finished and np.any(cmd.k)


def test_a_move_that_is_not_followed_does_not_settle():
    ctx = make_ctx("idle", PARK)
    ctx.sm.fire(Event.MOVE)
    path, law, tau = path_and_law(ctx, PARK, NEUTRAL)
    move = MoveController(ctx, path, law, tau, "to the neutral pose")
    follower = Follower(PARK)
    stuck = follower.xi.copy()
    for _ in range(1500):
        follower.step(move)
        follower.xi = stuck.copy()           # the links do not move
    assert ctx.sm.state == "moving"
