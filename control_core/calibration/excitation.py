"""The standard excitation of a calibration (docs/SPEC.md section 12b, "The excitation").

A trajectory the console runs like any run (constant gain k*, initial test, homing, running; it
halts like any run) so that the logs hold what the identification of the link model needs:

- **heave ramps** at several speeds, up and down: every link extends and retracts at several
  valve openings (c⁺, c⁻, viscous friction);
- **loadings**, offsets combined with tilts, with heave ramps at two speeds at each: each link's
  static force varies over about 90 kgf in both directions of motion, which separates the
  supply pressure from the Coulomb friction (the intercepts of (ξ̇/v)² against f), and the
  two speeds the viscous friction from the Coulomb friction;
- **small steps** of heave: valve commands near the deadband and the null offset;
- **a short chirp** of heave: the spool lag.

Every part is built from the neutral pose (``motion.neutral_pose``) and held within the motion
limits (``motion.max_velocity``, checked here); the whole is then passed through the off-line
check (control_core/safety/offline.py: stroke, cond(D), load margins, valve speeds) with the
payload in force. When the full-size excitation fails the check it is built again smaller (the
amplitudes and speeds scaled by :data:`SCALES`); when none passes it is refused with the check's
report of the smallest. Pure: numpy only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..errors import ControlCoreError
from ..model.kinematics import Geometry
from ..model.statics import Payload
from ..planning.trajectory import Trajectory
from ..safety.offline import check_trajectory

__all__ = ["EXCITATIONS", "MAX_DURATION_S", "SCALES", "ExcitationRefused", "Excitation", "standard_excitation",
           "build_excitation", "motion_limit_violations"]

#: The excitations the console builds (the API's ``{"excitation": NAME}``).
EXCITATIONS = ("standard",)
#: Longest excitation, s.
MAX_DURATION_S = 150.0
#: The sizes tried, largest first (amplitudes and speeds × scale) until one passes the check.
SCALES = (1.0, 0.75, 0.5)

#: Heave ramps: half range (cm) and speeds (cm/s), each up and down.
HEAVE_HALF_RANGE_CM = 8.0
HEAVE_SPEEDS_CM_S = (2.5, 8.0)
#: Offsets (cm) and tilts (deg) at which smaller heave ramps run: [x, y, alpha, beta] each; the
#: corners of the rated workspace that load each link most and least, neighbours one or two apart.
LOADINGS = ((10.0, 10.0, 10.0, -10.0), (10.0, 10.0, -10.0, -10.0), (10.0, -10.0, -10.0, -10.0),
            (10.0, -10.0, 10.0, -10.0), (-10.0, -10.0, 10.0, 10.0), (-10.0, -10.0, -10.0, 10.0),
            (-10.0, 10.0, -10.0, 10.0), (-10.0, 10.0, 10.0, 10.0))
LOADED_HALF_RANGE_CM = 5.0
LOADED_SPEEDS_CM_S = (3.0, 8.0)
#: Small heave steps (cm) around the neutral pose, each held STEP_HOLD_S.
STEPS_CM = (0.2, -0.2, 0.5, -0.5, 1.0, -1.0)
STEP_HOLD_S = 0.7
STEP_RISE_S = 0.1
#: The chirp: frequencies (Hz) swept over CHIRP_S, amplitude at most CHIRP_AMPLITUDE_CM and a
#: peak speed of CHIRP_SPEED_CM_S.
CHIRP_HZ = (0.3, 2.5)
CHIRP_S = 5.0
CHIRP_AMPLITUDE_CM = 1.0
CHIRP_SPEED_CM_S = 7.0
#: Holds: at the ends of a ramp and between parts, s.
HOLD_S = 0.5
MOVE_SPEED_FRACTION = 0.8


class ExcitationRefused(ControlCoreError):
    """No excitation passes the off-line check with the payload in force (``report``: the check's
    report of the smallest tried) or the motion limits (``report["violations"]``)."""

    def __init__(self, message: str, report: dict):
        super().__init__(message)
        self.report = report


@dataclass(frozen=True)
class Excitation:
    """A built and checked excitation: its trajectory, the scale it was built at and its safety report."""

    trajectory: Trajectory
    scale: float
    report: dict


class _Path:
    """Waypoints (t s, pose cm/deg) built segment by segment, each at a given speed."""

    def __init__(self, start: np.ndarray):
        self.t = [0.0]
        self.poses = [np.asarray(start, dtype=float)]

    @property
    def last(self) -> np.ndarray:
        return self.poses[-1]

    def hold(self, seconds: float) -> None:
        self.add(self.last, seconds)

    def add(self, pose, seconds: float) -> None:
        self.t.append(self.t[-1] + float(seconds))
        self.poses.append(np.asarray(pose, dtype=float))

    def move(self, pose, limits: np.ndarray, fraction: float = MOVE_SPEED_FRACTION) -> None:
        """To `pose` in a straight line at `fraction` of the per-DOF velocity limits."""
        pose = np.asarray(pose, dtype=float)
        seconds = float(np.max(np.abs(pose - self.last) / (fraction * limits)))
        if seconds > 0:
            self.add(pose, max(seconds, 0.05))

    def trajectory(self, name: str) -> Trajectory:
        poses = np.array(self.poses)
        poses[:, 3:] = np.radians(poses[:, 3:])
        return Trajectory(name, np.array(self.t), poses)


def _heave(path: _Path, centre: np.ndarray, half: float, speeds, limits: np.ndarray) -> None:
    """Ramps of z over centre ± half at each speed, up then down, holding at the ends."""
    low, high = centre.copy(), centre.copy()
    low[2] -= half
    high[2] += half
    path.move(low, limits)
    path.hold(HOLD_S)
    for speed in speeds:
        path.add(high, 2 * half / speed)
        path.hold(HOLD_S)
        path.add(low, 2 * half / speed)
        path.hold(HOLD_S)


def _steps(path: _Path, centre: np.ndarray, scale: float, limits: np.ndarray) -> None:
    path.move(centre, limits)
    path.hold(HOLD_S)
    for step in STEPS_CM:
        pose = centre.copy()
        pose[2] += step * max(scale, 0.5)
        path.add(pose, STEP_RISE_S)
        path.hold(STEP_HOLD_S)
        path.add(centre, STEP_RISE_S)
        path.hold(STEP_HOLD_S / 2)


def _chirp(path: _Path, centre: np.ndarray, scale: float, limits: np.ndarray, dt: float = 0.02) -> None:
    """z = centre + A(f) sin(φ(t)), f rising linearly; A(f) keeps the peak speed at CHIRP_SPEED_CM_S."""
    path.move(centre, limits)
    f0, f1 = CHIRP_HZ
    t0 = path.t[-1]
    n = int(round(CHIRP_S / dt))
    for k in range(1, n + 1):
        s = k * dt
        freq = f0 + (f1 - f0) * s / CHIRP_S
        phase = 2 * math.pi * (f0 * s + 0.5 * (f1 - f0) * s * s / CHIRP_S)
        amp = min(CHIRP_AMPLITUDE_CM, CHIRP_SPEED_CM_S * scale / (2 * math.pi * freq))
        taper = min(1.0, s / 0.5, (CHIRP_S - s) / 0.5)
        pose = centre.copy()
        pose[2] += taper * amp * math.sin(phase)
        path.add(pose, t0 + s - path.t[-1])
    path.hold(HOLD_S)


def build_excitation(cfg: Config, scale: float = 1.0) -> Trajectory:
    """The standard excitation at `scale` (amplitudes and speeds × scale), from and back to the
    neutral pose. Not checked: :func:`standard_excitation` checks it."""
    if not (math.isfinite(scale) and 0 < scale <= 1):
        raise ValueError(f"excitation scale must be in (0, 1], got {scale!r}")
    neutral = np.asarray(cfg.motion.neutral_pose, dtype=float)
    limits = np.asarray(cfg.motion.max_velocity, dtype=float)
    path = _Path(neutral)
    path.hold(1.0)
    _heave(path, neutral, HEAVE_HALF_RANGE_CM * scale, [v * scale for v in HEAVE_SPEEDS_CM_S], limits)
    for x, y, alpha, beta in LOADINGS:
        centre = neutral + scale * np.array([x, y, 0.0, alpha, beta, 0.0])
        _heave(path, centre, LOADED_HALF_RANGE_CM * scale, [v * scale for v in LOADED_SPEEDS_CM_S], limits)
    _steps(path, neutral, scale, limits)
    _chirp(path, neutral, scale, limits)
    path.move(neutral, limits)
    path.hold(1.0)
    return path.trajectory(f"calibration excitation (standard, scale {scale:g})")


def motion_limit_violations(cfg: Config, traj: Trajectory) -> list[dict]:
    """The segments of `traj` faster than ``motion.max_velocity`` on some DOF, as safety-report
    violations (kind ``motion``, value and limit in cm/s or deg/s)."""
    from ..model.pose import POSE_FIELDS, POSE_UNITS

    poses = traj.poses.copy()
    poses[:, 3:] = np.degrees(poses[:, 3:])
    speed = np.abs(np.diff(poses, axis=0)) / np.diff(traj.t)[:, None]
    limits = np.asarray(cfg.motion.max_velocity, dtype=float)
    out = []
    for j in np.flatnonzero((speed > limits * (1 + 1e-9)).any(axis=0)):
        k = int(np.argmax(speed[:, j]))
        unit = POSE_UNITS[POSE_FIELDS[j]] + "/s"
        out.append({"t": float(traj.t[k]), "kind": "motion", "link": None, "value": float(speed[k, j]),
                    "limit": float(limits[j]), "t_start": float(traj.t[k]), "t_end": float(traj.t[k + 1]),
                    "detail": f"{POSE_FIELDS[j]} moves at {speed[k, j]:.4g} {unit}, above motion.max_velocity "
                              f"{limits[j]:g} {unit}"})
    return out


def standard_excitation(cfg: Config, geom: Geometry, payload: Payload | None, cond_halt: float | None = None,
                        dt: float | None = None) -> Excitation:
    """The largest standard excitation (of :data:`SCALES`) that passes the off-line check with
    `payload` and `cond_halt` at the control period, within the motion limits and
    :data:`MAX_DURATION_S`. ExcitationRefused with the check's report when none does."""
    dt = 1.0 / cfg.control.rate_hz if dt is None else dt
    report: dict = {}
    for scale in SCALES:
        traj = build_excitation(cfg, scale)
        report = check_trajectory(cfg, geom, traj, payload, dt=dt, cond_halt=cond_halt).to_dict()
        extra = motion_limit_violations(cfg, traj)
        if traj.duration > MAX_DURATION_S:
            extra.append({"t": traj.duration, "kind": "duration", "link": None, "value": traj.duration,
                          "limit": MAX_DURATION_S, "t_start": 0.0, "t_end": traj.duration,
                          "detail": f"the excitation lasts {traj.duration:.1f} s, more than {MAX_DURATION_S:g} s"})
        if extra:
            report = {**report, "ok": False, "violations": report["violations"] + extra,
                      "violation_count": report["violation_count"] + len(extra)}
        report["scale"] = scale
        if report["ok"]:
            return Excitation(traj, scale, report)
    first = report["violations"][0]["detail"] if report["violations"] else "no detail"
    raise ExcitationRefused(
        f"no standard excitation passes the safety check with the payload in force "
        f"({report['violation_count']} violation(s) at the smallest scale {SCALES[-1]:g}; first: {first})", report)
