"""A toy operating mode written the way a new mode is added (docs/ARCHITECTURE.md, "A new
operating mode"): its controller, its loop method and one command declaration, all in this one
file. "nod": from holding, tilt the platform in pitch by ±degrees ``times`` times, jerk-limited
and checked against the envelope like every motion, then hold where it started."""
from __future__ import annotations

import math

import numpy as np

from control_core.model.kinematics import inverse_kinematics
from control_core.planning.generator import MotionGenerator, MotionLimits
from control_core.runtime.commands import REAL, Arg, Command, register
from control_core.runtime.controllers.base import motion_law, motion_tau
from control_core.runtime.controllers.move import MoveController
from control_core.runtime.controllers.path import MotionPath, motion_status
from control_core.runtime.loop import ControlLoop

NOD = register(Command("nod", (Arg("degrees", REAL, 3.0, "pitch amplitude, deg"), Arg("times", (int,), 2)),
                       ("holding",), doc="From holding: nod in pitch, then hold where it started."))


class NodController(MoveController):
    """A move through the nod's waypoints (β ± degrees, then back); MOVE_SETTLED holds at the end."""

    kind = "nod"

    def status(self) -> dict:
        status = super().status()
        if self.ctx.sm.state == "moving":
            status.update(kind="nod", label=self.label)
        return status


def nod_path(ctx, start: np.ndarray, degrees: float, times: int) -> MotionPath:
    tilt = np.array([0.0, 0.0, 0.0, 0.0, math.radians(degrees), 0.0])
    waypoints = [p for _ in range(times) for p in (start + tilt, start - tilt)] + [start.copy()]
    for i, p in enumerate(waypoints):
        verdict = ctx.envelope.check(p, None, None)[0]
        if not verdict.ok:
            raise ValueError(f"nod waypoint {i} (β = {math.degrees(p[4]):.1f} deg) is outside the envelope: "
                             f"{verdict.message}")
    gen = MotionGenerator(MotionLimits.from_config(ctx.cfg), ctx.envelope.dt)
    gen.reset(start)
    gen.set_target(waypoints[0])
    margin = -(ctx.cfg.links.length_tolerance_cm + ctx.cfg.safety.sensor_range_margin_cm)
    return MotionPath(gen, ctx.envelope, start.copy(), start.copy(), inverse_kinematics(ctx.geom, start),
                      waypoints[1:], None, margin)


class NodLoop(ControlLoop):
    def nod(self, degrees: float = 3.0, times: int = 2) -> None:
        if not (0.0 < degrees <= 10.0) or not (1 <= times <= 10):
            raise ValueError(f"nod: degrees must be in (0, 10] deg and times in 1..10; got {degrees} deg, {times}")

        def build(ctx, start):
            tau = motion_tau(ctx, start, start)
            return NodController(ctx, nod_path(ctx, start, degrees, times), motion_law(ctx, tau), tau,
                                 f"nodding ±{degrees:g} deg, {times} times")

        self.start_mode("nod", build)
