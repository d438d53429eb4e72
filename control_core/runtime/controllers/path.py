"""The path a motion controller follows: one online jerk-limited generator
(:class:`control_core.planning.generator.MotionGenerator`) checked against the on-line envelope
(:class:`control_core.planning.generator.Envelope`) each cycle before its pose becomes the reference.

A generated pose that would leave the envelope is not followed: the reference stays at the
last admissible pose (the generator is put at rest there) and a warning names the limit and the
value. Streamed targets are checked when they arrive (:meth:`MotionPath.admissible`).
:func:`follow` is the cycle every motion controller shares: the path's next pose, its link
references, the law's gains and the saturated valves.
"""
from __future__ import annotations

import numpy as np

from ...config import Config
from ...control.laws import Controller
from ...model.kinematics import Geometry, inverse_kinematics, length_jacobian
from ...planning.generator import Envelope, EnvelopeVerdict, MotionGenerator, MotionLimits, MotionStep
from ..records import pose_to_dict
from .base import Command, ControllerContext, CycleInput, valves

__all__ = ["MotionPath", "follow", "motion_status"]

_AT_REST = np.zeros(6)
_AT_REST.setflags(write=False)


class MotionPath:
    """The generator, the envelope, the final target and any waypoints before it, and the last
    admissible pose and link lengths."""

    __slots__ = ("generator", "envelope", "target", "length_margin", "last_ok", "last_lengths", "finished",
                 "waypoints", "path_margin", "feedforward", "velocity")

    def __init__(self, generator: MotionGenerator, envelope: Envelope, target: np.ndarray, start: np.ndarray,
                 lengths: np.ndarray, waypoints: list, length_margin: float | None, path_margin: float):
        self.generator, self.envelope, self.target = generator, envelope, target
        self.length_margin, self.path_margin = length_margin, path_margin
        self.last_ok, self.last_lengths = start, lengths
        self.finished = False
        self.waypoints = waypoints
        self.feedforward = True   # the reference's link speeds fed forward (docs/SPEC.md section 21)
        self.velocity = _AT_REST  # the pose velocity of the last reference (cm/s, rad/s)

    @classmethod
    def create(cls, cfg: Config, geom: Geometry, envelope: Envelope, start: np.ndarray, target: np.ndarray,
               speed_scale: float = 1.0, park: bool = False) -> "MotionPath":
        limits = MotionLimits.from_config(cfg)
        if speed_scale != 1.0:
            limits = limits.scaled(speed_scale)
        gen = MotionGenerator(limits, envelope.dt)
        gen.reset(start)
        target = np.asarray(target, float).copy()
        waypoints = [target]
        margin = None
        if park:
            # Parking ends at the fully retracted stop, where only the range check's tolerance
            # applies. A straight approach from a tilted pose would take one link past its stop
            # before the others arrive, so it goes first to a level pose above the park pose, then
            # straight down (every link shortening together).
            margin = -cfg.links.length_tolerance_cm
            above = target + np.array([0.0, 0.0, cfg.motion.park_approach_cm, 0.0, 0.0, 0.0])
            if not np.allclose(np.asarray(start, float), target, atol=1e-6):
                waypoints = [above, target]
        gen.set_target(waypoints[0])
        path_margin = -(cfg.links.length_tolerance_cm + cfg.safety.sensor_range_margin_cm)
        return cls(gen, envelope, target, np.asarray(start, float).copy(), inverse_kinematics(geom, start),
                   waypoints[1:], margin, path_margin)

    @property
    def pose(self) -> np.ndarray:
        """The generator's current pose (cm, rad): where a next motion starts from."""
        return self.generator.pose

    def admissible(self, pose: np.ndarray) -> EnvelopeVerdict:
        """The envelope's verdict on a target pose (cm, rad), static rules only."""
        return self.envelope.check(pose, None, self.length_margin)[0]

    def retarget(self, target: np.ndarray) -> None:
        self.target = np.asarray(target, float).copy()
        self.waypoints = []
        self.generator.set_target(self.target)
        self.finished = False

    def aim(self, target: np.ndarray) -> None:
        """The final target is ``target`` (cm, rad), followed by a controller of its own (a stream's
        follower), the generator not aimed at it."""
        self.target = np.asarray(target, float).copy()
        self.waypoints = []
        self.finished = False

    def reference(self, warnings: list[str], step: MotionStep | None = None) -> np.ndarray:
        """One cycle: the next admissible reference pose (cm, rad): the generator's next step, or
        ``step`` (a reference computed elsewhere from the generator's state, e.g. a stream's)."""
        if step is None:
            step = self.generator.step()
        # Targets are admitted with the envelope's margin (`admissible`); the generated path
        # between admitted poses is held to the range the on-line check itself allows.
        verdict, lengths = self.envelope.check(step.pose, self.last_lengths, self.path_margin)
        if not verdict.ok:
            # Not followed: the reference stays at the last admissible pose, at rest, still aimed
            # where it was going (a stream's next target, or a move's, retried from here).
            warnings.append(f"envelope: {verdict.message}; holding the last admissible pose")
            aim = self.generator.target
            self.generator.reset(self.last_ok)
            self.generator.set_target(aim if aim is not None else self.last_ok)
            self.finished = False
            self.velocity = _AT_REST
            return self.last_ok.copy()
        self.last_ok = step.pose
        self.velocity = step.velocity if self.feedforward else _AT_REST
        self.last_lengths = lengths
        self.finished = step.finished and not self.waypoints
        if step.finished and self.waypoints:
            self.generator.set_target(self.waypoints.pop(0))
        return step.pose

    def settled(self, r: np.ndarray, xi: np.ndarray, tolerance_cm: float) -> bool:
        """At the final target (not merely held at the envelope) with every link within
        ``tolerance_cm`` of its reference."""
        return (self.finished and float(np.max(np.abs(self.last_ok - self.target))) < 1e-9
                and float(np.max(np.abs(r - xi))) <= tolerance_cm)

    def seconds_left(self) -> float:
        return 0.0 if self.finished else max(0.0, self.generator.duration())


def follow(ctx: ControllerContext, path: MotionPath, law: Controller, inp: CycleInput,
           step: MotionStep | None = None) -> Command:
    """One cycle of a motion controller: the path's next pose (or ``step``) through the envelope,
    its link references, the law's gains and the saturated valves (a load-margin fault: valves
    zero, the fault named, the controller finished)."""
    pose_cmd = path.reference(inp.warnings, step)
    r = path.last_lengths - ctx.retracted     # the envelope's IK of pose_cmd, eq. (7)
    # With feedforward, ṙ = J(q)·q̇: the generator's pose velocity through the link Jacobian.
    rdot = length_jacobian(ctx.geom, pose_cmd) @ path.velocity if path.feedforward else None
    k, u, _, fault, u_cmd = valves(ctx, law, r - inp.xi, inp.f, inp.warnings, rdot)
    if fault is not None:
        return Command(r, np.zeros(6), np.zeros(6), pose_cmd, 0.0, fault=fault, finished=True)
    return Command(r, k, u, pose_cmd, 0.0, u_cmd=u_cmd)


def motion_status(kind: str, label: str, path: MotionPath, law: Controller) -> dict:
    """The telemetry of a motion controller (``ControlLoop.motion_status`` without the session)."""
    return {"kind": kind, "label": label, "target": pose_to_dict(path.target), "seconds_left": path.seconds_left(),
            "controller": law.name, "gain": law.gain, "tau": law.tau, "feedforward": path.feedforward,
            "stream": None}
