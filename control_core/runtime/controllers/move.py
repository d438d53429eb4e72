"""Engage, move and hold: a jerk-limited move to a pose (engage: ``motion.neutral_pose``) in
``moving``, then closed-loop at it in ``holding`` (MOVE_SETTLED once the path has reached the
target and every link is within ``motion.settle_tolerance_cm`` of its reference).

A stopped stream hands its path to a MoveController in ``holding`` (the kind and label follow
the state: the state machine is the only place the phase is kept)."""
from __future__ import annotations

import logging

from ...control.laws import Controller
from ..states import Event
from .base import Command, ControllerContext, CycleInput, LoopController
from .path import MotionPath, follow, motion_status

__all__ = ["MoveController"]

log = logging.getLogger("control_core.runtime.loop")


class MoveController(LoopController):
    kind = "move"

    def __init__(self, ctx: ControllerContext, path: MotionPath, law: Controller, tau: float, label: str):
        self.ctx, self.path, self.law, self.tau, self.label = ctx, path, law, tau, label

    def update(self, inp: CycleInput) -> Command:
        cmd = follow(self.ctx, self.path, self.law, inp)
        sm = self.ctx.sm
        if (cmd.fault is None and sm.state == "moving"
                and self.path.settled(cmd.r, inp.xi, self.ctx.cfg.motion.settle_tolerance_cm)):
            sm.fire(Event.MOVE_SETTLED)
            log.info("holding")
        return cmd

    def status(self) -> dict:
        if self.ctx.sm.state == "moving":
            return motion_status("move", self.label, self.path, self.law)
        return motion_status("hold", "holding", self.path, self.law)
