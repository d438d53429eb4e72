"""The loop's controllers driven on their own (no driver, no loop): a context on the shipped
configuration and an ideal follower (each link at its reference one cycle later)."""
from __future__ import annotations

import numpy as np

from control_core.config import load_config
from control_core.control.estimator import PoseEstimator
from control_core.model.kinematics import Geometry, inverse_kinematics
from control_core.planning.generator import Envelope
from control_core.runtime.controllers import CycleInput, MotionPath
from control_core.runtime.controllers.base import ControllerContext, motion_law, motion_tau
from control_core.runtime.scheduler import Timing
from control_core.runtime.states import StateMachine
from control_core.model.statics import Payload, StaticsModel, static_forces

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
RETRACTED = CFG.links.retracted_length_cm


def deg(x, y, z, a, b, g) -> np.ndarray:
    return np.array([x, y, z, np.radians(a), np.radians(b), np.radians(g)])


PARK = deg(*CFG.motion.park_pose)
NEUTRAL = deg(*CFG.motion.neutral_pose)


def make_ctx(state: str = "idle", pose: np.ndarray | None = None) -> ControllerContext:
    """A context in `state` with the estimator at `pose` (cm, rad; known)."""
    statics = StaticsModel.build(CFG, GEOM, Payload())
    est = PoseEstimator(CFG, GEOM, DT)
    if pose is not None:
        est.pose, est.known = np.asarray(pose, float).copy(), True
    return ControllerContext(CFG, GEOM, DT, StateMachine(state), est, Timing(), Payload(),
                             Envelope(CFG, GEOM, statics, DT, CFG.envelope_cond_limit()))


def path_and_law(ctx: ControllerContext, start, target, park: bool = False):
    tau = motion_tau(ctx, start, target)
    path = MotionPath.create(CFG, GEOM, ctx.envelope, np.asarray(start, float), np.asarray(target, float),
                             park=park)
    return path, motion_law(ctx, tau), tau


class Follower:
    """Feeds a controller the ideal plant's answer: ξ = the previous cycle's reference, f the
    static forces of the previous reference pose."""

    def __init__(self, start_pose):
        self.cycle = 0
        self.pose = np.asarray(start_pose, float).copy()
        self.xi = inverse_kinematics(GEOM, self.pose) - RETRACTED
        self.statics = StaticsModel.build(CFG, GEOM, Payload())

    def now(self) -> float:
        """The simulated time of the current cycle, s (a controller's clock in these tests)."""
        return self.cycle * DT

    def step(self, controller, ctx: ControllerContext | None = None):
        self.cycle += 1
        warnings: list[str] = []
        f = static_forces(self.statics, self.pose).f_p
        cmd = controller.update(CycleInput(self.cycle, self.xi.copy(), f, warnings))
        if cmd.pose_cmd is not None:
            self.pose = np.asarray(cmd.pose_cmd, float).copy()
            self.xi = np.asarray(cmd.r, float).copy()
        if ctx is not None:
            ctx.estimator.pose = self.pose.copy()
        return cmd, warnings
