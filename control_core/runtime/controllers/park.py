"""Park: a jerk-limited move to the park pose (``motion.park_pose``) → ``parked`` with the valves zero.

Active in ``parking``; when the path has reached the park pose and every link is within
``motion.settle_tolerance_cm`` of its reference, it fires PARK_SETTLED and hands the slot back."""
from __future__ import annotations

import logging

from ...control.laws import Controller
from ..states import Event
from .base import Command, ControllerContext, CycleInput, LoopController, rest
from .path import MotionPath, follow, motion_status

__all__ = ["ParkController"]

log = logging.getLogger("control_core.runtime.loop")


class ParkController(LoopController):
    kind = "park"

    def __init__(self, ctx: ControllerContext, path: MotionPath, law: Controller, tau: float, label: str):
        self.ctx, self.path, self.law, self.tau, self.label = ctx, path, law, tau, label

    def update(self, inp: CycleInput) -> Command:
        cmd = follow(self.ctx, self.path, self.law, inp)
        if cmd.fault is None and self.path.settled(cmd.r, inp.xi, self.ctx.cfg.motion.settle_tolerance_cm):
            self.ctx.sm.fire(Event.PARK_SETTLED)
            log.info("parked")
            return rest(cmd.r, cmd.pose_cmd, finished=True)
        return cmd

    def status(self) -> dict:
        return motion_status("park", self.label, self.path, self.law)
