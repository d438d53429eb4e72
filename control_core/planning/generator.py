"""Online jerk-limited motion in pose space (ruckig), and the on-line envelope a generated pose
must stay inside before it becomes the reference.

Every motion that is not a trajectory file — park, engage, move to a pose, a run's homing and
streaming — is one :class:`MotionGenerator`: six degrees of freedom (the pose of docs/SPEC.md section 3) with per-DOF limits on velocity, acceleration and jerk,
in the loop's units (x, y, z in cm; α, β, γ in rad; the configured limits are in cm and
degrees and converted once), one cycle computed per control period (ruckig's ``update(input, output)`` then
``output.pass_to_input(input)``). The target may change at any cycle (streaming): the generator
continues from its current position, velocity and acceleration, so the reference stays within
the limits whatever the targets do.

:class:`Envelope` checks one pose against what the machine can do, with the same definitions as
the off-line check (:mod:`control_core.safety.offline`): link lengths within the stroke less a margin,
cond(D) below the streaming limit, load margins (43)/(44) above a floor, and the link speeds the
motion asks against what the valves deliver under the static load.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import (ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError, Synchronization,
                    Trajectory)

from ..config import Config
from ..errors import ControlCoreError, SingularConfiguration
from ..model.geometry import Geometry
from ..model.kinematics import inverse_kinematics, length_range
from ..model.statics import StaticsModel, static_forces

__all__ = ["MotionError", "MotionLimits", "MotionStep", "MotionGenerator", "Envelope", "EnvelopeVerdict",
           "MAX_MOVE_S", "generated_path"]

#: Longest move, park or engage path the generator is sampled along for the off-line check, s.
MAX_MOVE_S = 120.0

class MotionError(ControlCoreError):
    """The generator refused its input (a limit not positive, a target not finite)."""


@dataclass(frozen=True)
class MotionLimits:
    """Per-DOF limits, each shape (6,), in the loop's units: velocity (cm/s, rad/s), acceleration
    (cm/s², rad/s²), jerk (cm/s³, rad/s³), in the order x, y, z, α, β, γ."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    @classmethod
    def from_config(cls, cfg: Config) -> "MotionLimits":
        m = cfg.motion
        to_loop = np.array([1.0, 1.0, 1.0, math.pi / 180, math.pi / 180, math.pi / 180])
        return cls(np.asarray(m.max_velocity, float) * to_loop, np.asarray(m.max_acceleration, float) * to_loop,
                   np.asarray(m.max_jerk, float) * to_loop)

    def scaled(self, speed_scale: float) -> "MotionLimits":
        """Limits for a move at ``speed_scale`` (0 < s <= 1) of the full speed: velocity × s,
        acceleration × s², jerk × s³, so the whole profile is the same one slowed in time."""
        if not (isinstance(speed_scale, (int, float)) and math.isfinite(speed_scale) and 0 < speed_scale <= 1):
            raise MotionError(f"speed_scale must be in (0, 1], got {speed_scale!r}")
        s = float(speed_scale)
        return MotionLimits(self.velocity * s, self.acceleration * s * s, self.jerk * s ** 3)


class MotionStep:
    """One cycle of the generator: the reference pose (cm, rad), its velocity and acceleration
    (units of :class:`MotionLimits`; made arrays only when asked: the loop uses the pose), and
    whether the target is reached at rest."""

    __slots__ = ("pose", "finished", "_velocity", "_acceleration")

    def __init__(self, pose: np.ndarray, velocity, acceleration, finished: bool):
        self.pose = pose
        self.finished = finished
        self._velocity = velocity
        self._acceleration = acceleration

    @property
    def velocity(self) -> np.ndarray:
        return np.array(self._velocity, dtype=float)

    @property
    def acceleration(self) -> np.ndarray:
        return np.array(self._acceleration, dtype=float)


class MotionGenerator:
    """Jerk-limited online trajectory generation over the six pose DOF (ruckig, Position control).

    ``reset(pose)`` puts it at rest at a pose; ``set_target(pose)`` (any cycle) aims it; each
    ``step()`` advances one period ``dt`` (s) and returns the new reference.
    """

    def __init__(self, limits: MotionLimits, dt: float):
        if not (math.isfinite(dt) and dt > 0):
            raise MotionError(f"dt must be a finite number > 0 s, got {dt!r}")
        for name, arr in (("velocity", limits.velocity), ("acceleration", limits.acceleration),
                          ("jerk", limits.jerk)):
            a = np.asarray(arr, float)
            if a.shape != (6,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
                raise MotionError(f"motion {name} limits must be 6 finite numbers > 0, got {arr!r}")
        self.dt = float(dt)
        self.limits = limits
        self._otg = Ruckig(6, self.dt)
        self._inp = InputParameter(6)
        self._out = OutputParameter(6)
        self._apply_limits(limits)
        self._target: np.ndarray | None = None
        self._probe: MotionGenerator | None = None     # for stop_pose and stop_path
        self.reset(np.zeros(6))

    def _apply_limits(self, limits: MotionLimits) -> None:
        self._inp.max_velocity = [float(v) for v in limits.velocity]
        self._inp.max_acceleration = [float(v) for v in limits.acceleration]
        self._inp.max_jerk = [float(v) for v in limits.jerk]

    @property
    def pose(self) -> np.ndarray:
        return np.array(self._inp.current_position)

    @property
    def velocity(self) -> np.ndarray:
        return np.array(self._inp.current_velocity)

    @property
    def acceleration(self) -> np.ndarray:
        return np.array(self._inp.current_acceleration)

    @property
    def target(self) -> np.ndarray | None:
        return None if self._target is None else self._target.copy()

    def reset(self, pose: np.ndarray) -> None:
        """At rest at ``pose`` (x, y, z cm; α, β, γ rad), aimed at it."""
        q = self._finite_pose(pose, "pose")
        self._inp.current_position = list(q)
        self._inp.current_velocity = [0.0] * 6
        self._inp.current_acceleration = [0.0] * 6
        self._set(q)

    def set_target(self, pose: np.ndarray, limits: MotionLimits | None = None) -> None:
        """Aim at ``pose``, reached at rest; optional limits (e.g. :meth:`MotionLimits.scaled`)."""
        q = self._finite_pose(pose, "target")
        if limits is not None:
            self.limits = limits
            self._apply_limits(limits)
        self._set(q)

    def set_target_state(self, pose: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                         independent: bool = False) -> None:
        """Aim at ``pose`` reached with ``velocity`` and ``acceleration`` (a streamed target's state,
        within the limits: :func:`control_core.planning.stream_follower.bounded_state`). With
        ``independent`` each DOF reaches its own target in its own shortest time (no time
        synchronisation: a DOF already near its target is not slowed to arrive with the others)."""
        q = self._finite_pose(pose, "target")
        v, a = self._finite_pose(velocity, "target velocity"), self._finite_pose(acceleration, "target acceleration")
        if np.any(np.abs(v) > self.limits.velocity) or np.any(np.abs(a) > self.limits.acceleration):
            raise MotionError(f"target state beyond the limits: velocity {v.tolist()}, acceleration {a.tolist()}")
        self._set(q, v, a)
        if independent:
            self._inp.synchronization = Synchronization.No

    def set_state(self, pose: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                  within_limits: bool = True) -> None:
        """Put the generator's current state at ``pose`` (cm, rad) moving with ``velocity`` and
        ``acceleration`` (a reference computed elsewhere, e.g. a stream followed directly), its
        target unchanged: a later step, stop or hold continues from that state. MotionError for a
        state beyond the limits unless ``within_limits`` is False (ruckig then first brakes to them)."""
        q = self._finite_pose(pose, "pose")
        v, a = self._finite_pose(velocity, "velocity"), self._finite_pose(acceleration, "acceleration")
        if within_limits and (np.any(np.abs(v) > self.limits.velocity * (1 + 1e-9)) or
                              np.any(np.abs(a) > self.limits.acceleration * (1 + 1e-9))):
            raise MotionError(f"state beyond the limits: velocity {v.tolist()}, acceleration {a.tolist()}")
        self._inp.current_position = q.tolist()
        self._inp.current_velocity = v.tolist()
        self._inp.current_acceleration = a.tolist()

    def stop(self) -> None:
        """Come to rest wherever the limits allow: ruckig's velocity interface to zero velocity and
        acceleration, no target position (never planned back to where the stop began). Each DOF
        moves on in its direction of travel until rest; the target becomes the pose at rest."""
        self._inp.control_interface = ControlInterface.Velocity
        # Each DOF stops on its own: time-synchronising DOFs that are nearly at rest fails in ruckig.
        self._inp.synchronization = Synchronization.No
        self._inp.target_velocity = [0.0] * 6
        self._inp.target_acceleration = [0.0] * 6
        self._target = None
        self.stopping = True

    def _set(self, q: np.ndarray, v=None, a=None) -> None:
        self._inp.control_interface = ControlInterface.Position
        self._inp.synchronization = Synchronization.Time
        self.stopping = False
        self._target = q
        self._inp.target_position = list(q)
        self._inp.target_velocity = [0.0] * 6 if v is None else [float(x) for x in v]
        self._inp.target_acceleration = [0.0] * 6 if a is None else [float(x) for x in a]

    @staticmethod
    def _finite_pose(pose, what: str) -> np.ndarray:
        q = np.asarray(pose, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise MotionError(f"{what} must be 6 finite numbers (x, y, z cm; alpha, beta, gamma rad), got {pose!r}")
        return q

    def step(self) -> MotionStep:
        """One period: the next reference pose within the limits."""
        try:
            res = self._otg.update(self._inp, self._out)
        except RuckigError as exc:  # an input it cannot plan (e.g. a target beyond its numeric range)
            if not self._at_rest_but_for_rounding():
                raise MotionError(f"trajectory generation failed: {exc or 'input out of range'}") from None
            res = self._otg.update(self._inp, self._out)   # the rounding residue cleared: plan again
        if res not in (Result.Working, Result.Finished):
            raise MotionError(f"trajectory generation failed ({res.name})")
        self._out.pass_to_input(self._inp)
        out = self._out
        pose = np.array(out.new_position)
        if self.stopping and res == Result.Finished:
            # At rest: held there, from rest exactly (a velocity of 1e-16 left by rounding makes
            # ruckig's time synchronisation fail on the next plan).
            self._inp.current_velocity = [0.0] * 6
            self._inp.current_acceleration = [0.0] * 6
            self._set(pose)
        return MotionStep(pose, out.new_velocity, out.new_acceleration, res == Result.Finished)

    def _at_rest_but_for_rounding(self, tol: float = 1e-9) -> bool:
        """The state is at rest but for rounding residue (|v|, |a| < tol): zero it and say so."""
        inp = self._inp
        if max(map(abs, inp.current_velocity)) >= tol or max(map(abs, inp.current_acceleration)) >= tol:
            return False
        inp.current_velocity = [0.0] * 6
        inp.current_acceleration = [0.0] * 6
        return True

    def stop_path(self, max_s: float = MAX_MOVE_S) -> np.ndarray:
        """The poses (n, 6) a :meth:`stop` from the current state passes through, one per period,
        computed without changing this generator (for the envelope check of the stopping path)."""
        probe = self._stop_probe()
        poses = [probe.pose]
        for _ in range(int(max_s / self.dt)):
            step = probe.step()
            poses.append(step.pose)
            if step.finished:
                break
        return np.array(poses)

    def _stop_probe(self) -> "MotionGenerator":
        """A generator of this one's limits and period at its current state, stopping: one kept
        for the purpose (a stream asks where a stop would end every cycle; a new ruckig instance
        each time would cost more than the plan)."""
        probe = self._probe
        if probe is None or probe.limits is not self.limits:
            probe = self._probe = MotionGenerator(self.limits, self.dt)
        probe._inp.current_position = list(self._inp.current_position)
        probe._inp.current_velocity = list(self._inp.current_velocity)
        probe._inp.current_acceleration = list(self._inp.current_acceleration)
        probe.stop()
        return probe

    def stop_pose(self) -> np.ndarray:
        """Where a :meth:`stop` from the current state would come to rest (cm, rad), computed in
        one plan without changing this generator (cheaper than :meth:`stop_path`)."""
        probe = self._stop_probe()
        traj = _plan(probe._otg, probe._inp)
        position, _, _ = traj.at_time(traj.duration)
        return np.array(position, dtype=float)

    def planned_duration(self) -> float:
        """Time to reach the target from the current state, s, computed now (no step taken)."""
        return float(_plan(self._otg, self._inp).duration)

    def duration(self) -> float:
        """Time left to reach the target from the current state, s (as last computed)."""
        return float(self._out.trajectory.duration) if self._out.trajectory is not None else 0.0


@dataclass(frozen=True)
class EnvelopeVerdict:
    """None of the fields set: admissible. Else the limit that fails, its value and bound."""

    ok: bool
    kind: str | None = None       # "length" | "cond" | "load_margin" | "speed" | "workspace"
    link: int | None = None       # 1-6
    value: float | None = None
    limit: float | None = None
    unit: str = ""
    message: str = ""


_OK = EnvelopeVerdict(True)


class Envelope:
    """The on-line envelope for one pose (and the link speeds that reach it).

    - ``length``: every link l_i of eq. (7) within [min + margin, max − margin] cm, or, inside the
      margin (never past the range check's tolerance), moving back towards mid-stroke;
    - ``cond``: cond(D) of eq. (33) below ``cond_limit`` (the streaming limit, under the halt
      threshold);
    - ``load_margin``: both margins of (43)/(44) at the pose's static forces above ``margin_min_kgf``;
    - ``speed``: the link speeds of this period, |Δl_i| / dt, within ``speed_margin`` of what the
      valves deliver at ±u_max under the static load (:func:`hydraulics.max_link_speeds`).
    """

    def __init__(self, cfg: Config, geom: Geometry, statics: StaticsModel, dt: float,
                 cond_limit: float | None = None):
        self.cfg = cfg
        self.geom = geom
        self.statics = statics
        self.dt = float(dt)
        m = cfg.motion
        self.length_margin = m.envelope_length_margin_cm
        self.margin_min = m.envelope_load_margin_kgf
        self.cond_limit = float(cond_limit if cond_limit is not None else m.stream_cond_limit)
        self.speed_margin = cfg.safety.speed_margin

    def check(self, pose: np.ndarray, previous_lengths: np.ndarray | None = None,
              length_margin: float | None = None) -> tuple[EnvelopeVerdict, np.ndarray | None]:
        """The verdict for ``pose`` (cm, rad) and its link lengths (cm; None when IK fails).
        ``previous_lengths``: the lengths one period earlier, for the speed rule. ``length_margin``
        (cm) replaces the configured margin: parking goes to the fully retracted end, where only
        the length tolerance of the range check applies (pass ``-links.length_tolerance_cm``)."""
        links = self.cfg.links
        try:
            lengths = inverse_kinematics(self.geom, np.asarray(pose, float))
        except (ControlCoreError, ValueError) as exc:
            return EnvelopeVerdict(False, "workspace", message=f"pose outside the workspace: {exc}"), None
        margin = self.length_margin if length_margin is None else float(length_margin)
        lo, hi = links.min_length_cm + margin, links.max_length_cm - margin
        ls = lengths.tolist()  # six floats: plain Python comparisons are the cheap path each cycle
        if min(ls) < lo or max(ls) > hi:
            prev = previous_lengths.tolist() if previous_lengths is not None else None
            # Never past the range by more than the on-line check allows a measured length (the
            # tolerance and the sensor margin: a motion starts from a noisy measured pose).
            hard_lo, hard_hi = length_range(links, self.cfg.safety.sensor_range_margin_cm)
            bad = [k for k, v in enumerate(ls)
                   if (v < lo and (prev is None or v < prev[k] or v < hard_lo))
                   or (v > hi and (prev is None or v > prev[k] or v > hard_hi))]
            i = bad[0] if bad else None
        else:
            i = None
        if i is not None:
            # Inside the margin, a link may only move back towards mid-stroke (a motion that
            # starts at an end stop, e.g. from the park pose, is not refused for where it starts).
            bound = lo if ls[i] < lo else hi
            return EnvelopeVerdict(False, "length", i + 1, ls[i], float(bound), "cm",
                                   f"link {i + 1} length {ls[i]:.2f} cm beyond {bound:.2f} cm "
                                   f"(stroke less a {margin:g} cm margin)"), lengths
        try:
            res = static_forces(self.statics, np.asarray(pose, float))
        except SingularConfiguration as exc:
            return EnvelopeVerdict(False, "cond", None, float(exc.cond), self.cond_limit, "",
                                   f"singular configuration: {exc}"), lengths
        if not res.cond < self.cond_limit:
            return EnvelopeVerdict(False, "cond", None, float(res.cond), self.cond_limit, "",
                                   f"cond(D) = {res.cond:.0f} above the streaming limit {self.cond_limit:g}"), lengths
        act = self.cfg.actuator
        f = res.f_p.tolist()
        push = [act.push_capacity + v for v in f]   # radicands of (43)/(44), as hydraulics.load_margins
        pull = [act.pull_capacity - v for v in f]
        if min(push) <= self.margin_min or min(pull) <= self.margin_min:
            side, values = ("push", push) if min(push) <= min(pull) else ("pull", pull)
            i = values.index(min(values))
            return EnvelopeVerdict(False, "load_margin", i + 1, values[i], self.margin_min, "kgf",
                                   f"link {i + 1} {side} load margin {values[i]:.1f} kgf "
                                   f"at or below {self.margin_min:g} kgf"), lengths
        if previous_lengths is not None:
            k = act.c_w * act.u_max_v / act.area_factor * self.speed_margin  # hydraulics.max_link_speeds
            for i, (l_new, l_old) in enumerate(zip(ls, previous_lengths.tolist())):
                speed = (l_new - l_old) / self.dt
                allowed = k * math.sqrt(push[i] if speed >= 0 else pull[i])
                if abs(speed) > allowed:
                    return EnvelopeVerdict(False, "speed", i + 1, abs(speed), allowed, "cm/s",
                                           f"link {i + 1} speed {abs(speed):.1f} cm/s above the valves' "
                                           f"{allowed:.1f} cm/s"), lengths
        return _OK, lengths


def generated_path(limits: MotionLimits, dt: float, start: np.ndarray, target: np.ndarray,
                   speed_scale: float = 1.0, max_s: float = MAX_MOVE_S) -> np.ndarray:
    """The poses (n >= 2, 6) (cm, rad), one per control period dt (s), the generator takes from
    ``start`` to ``target`` at rest with `limits` scaled to ``speed_scale``. MotionError for a
    speed_scale or a target it refuses, or a path longer than ``max_s`` seconds."""
    gen = MotionGenerator(limits.scaled(speed_scale), dt)
    gen.reset(start)
    gen.set_target(target)
    poses = [gen.pose]
    for _ in range(int(max_s / dt)):
        step = gen.step()
        poses.append(step.pose)
        if step.finished:
            break
    else:
        raise MotionError(f"the move would take longer than {max_s:g} s at speed_scale {speed_scale:g}")
    if len(poses) < 2:
        poses.append(poses[0])
    return np.array(poses)


def _plan(otg, inp) -> Trajectory:
    """One whole plan of ``otg`` from ``inp`` (no step taken); MotionError when ruckig refuses."""
    traj = Trajectory(6)
    try:
        res = otg.calculate(inp, traj)
    except RuckigError as exc:
        raise MotionError(f"trajectory generation failed: {exc or 'input out of range'}") from None
    if res not in (Result.Working, Result.Finished):
        raise MotionError(f"trajectory generation failed ({res.name})")
    return traj
