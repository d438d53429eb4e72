"""The run controller on its own: initial test (valves zero at rest) → homing → running → done,
each phase through the state machine, with the trajectory time and the run's end."""
from __future__ import annotations

import numpy as np

from control_core.control.laws import build_controller
from control_core.runtime.records import RunSpec
from control_core.planning.reference import TrajectoryReference
from control_core.runtime.controllers import RunController
from control_core.planning.trajectory import preset
from support.controllers import CFG, DT, GEOM, RETRACTED, Follower, make_ctx

START = np.array([0.0, 0.0, 65.0, 0.0, 0.0, 0.0])


def make_run(controller="constant"):
    ctx = make_ctx("idle", START)
    traj = preset("experiment1")
    law = build_controller(controller, CFG, DT, gain=1.8, tau=0.16)
    run = RunController(ctx, RunSpec("r1", traj, controller, gain=1.8, tau=0.16), law,
                        TrajectoryReference(traj, GEOM, RETRACTED, DT))
    return ctx, run, traj


def test_a_run_goes_through_its_phases_and_ends_done():
    ctx, run, traj = make_run()
    run.on_activate(0)
    assert ctx.sm.state == "initial_test" and run.status() is None
    follower = Follower(START)
    seen, times = [], []
    for _ in range(int((traj.duration + 30) / DT)):
        cmd, _ = follower.step(run, ctx)
        state = ctx.sm.state
        if not seen or seen[-1] != state:
            seen.append(state)
        if state == "initial_test":
            assert not np.any(cmd.u) and cmd.t < 0
        if state == "running":
            times.append(cmd.t)
        if state == "done":
            break
    assert seen == ["initial_test", "homing", "running", "done"]
    assert times[0] == 0.0 and abs(times[-1] - traj.duration) < DT + 1e-9
    assert not np.any(cmd.u)                            # done: valves zero
    end = run.end("done", follower.cycle, None, 10.0)
    assert end.run_id == "r1" and end.status == "done" and end.halt_reason is None
    assert end.metrics["status"] == "done"


def test_a_halted_run_keeps_its_reference_at_rest_and_ends_with_the_reason():
    ctx, run, _ = make_run()
    run.on_activate(0)
    follower = Follower(START)
    follower.step(run, ctx)
    ctx.sm.halt()
    cmd, _ = follower.step(run, ctx)
    assert ctx.sm.state == "halted" and not np.any(cmd.u)
    assert np.allclose(cmd.pose_cmd, START)
    end = run.end("halted", follower.cycle, "operator halt", 10.0)
    assert end.status == "halted" and end.halt_reason == "operator halt"
