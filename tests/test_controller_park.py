"""The park controller on its own: a jerk-limited move to the park pose, then PARK_SETTLED with
the valves zero and the slot handed back."""
from __future__ import annotations

import numpy as np

from control_core.runtime.controllers import ParkController
from control_core.runtime.states import Event
from support.controllers import NEUTRAL, PARK, Follower, make_ctx, path_and_law


def test_park_moves_to_the_park_pose_and_hands_back_with_the_valves_zero():
    ctx = make_ctx("idle", NEUTRAL)
    ctx.sm.fire(Event.PARK)
    path, law, tau = path_and_law(ctx, NEUTRAL, PARK, park=True)
    park = ParkController(ctx, path, law, tau, "to the park pose")
    status = park.status()
    assert status["kind"] == "park" and status["label"] == "to the park pose" and status["tau"] == tau
    follower = Follower(NEUTRAL)
    for _ in range(3000):
        cmd, _ = follower.step(park)
        assert cmd.fault is None
        if cmd.finished:
            break
        assert ctx.sm.state == "parking"
    assert cmd.finished and ctx.sm.state == "parked"
    assert not np.any(cmd.u) and not np.any(cmd.k)
    assert np.allclose(cmd.pose_cmd, PARK, atol=1e-6)


def test_park_goes_level_above_the_park_pose_before_going_down():
    ctx = make_ctx("idle", NEUTRAL)
    ctx.sm.fire(Event.PARK)
    tilted = NEUTRAL + np.array([0, 0, 0, 0.05, -0.05, 0])
    path, law, tau = path_and_law(ctx, tilted, PARK, park=True)
    park = ParkController(ctx, path, law, tau, "to the park pose")
    follower = Follower(tilted)
    poses = []
    for _ in range(3000):
        cmd, _ = follower.step(park)
        poses.append(cmd.pose_cmd)
        if cmd.finished:
            break
    poses = np.array(poses)
    level = np.flatnonzero(np.all(np.abs(poses[:, 3:]) < 1e-9, axis=1))
    assert level.size and poses[level[0], 2] > PARK[2]      # level while still above the park pose
