"""A run's reference along its trajectory: the commanded pose and r_i(t) at each control period.

The running phase samples the trajectory at t = n·dt (n cycles since it began), held at the last
pose after the end. Those poses and their reference displacements r_i = l_i(pose) − retracted
length (eq. (7)) are computed once, batched, when the run is accepted (in the caller's thread,
in short chunks, outside the control cycle), so a cycle only looks them up. A trajectory with more periods than
:data:`TABLE_MAX_PERIODS` (memory) is evaluated cycle by cycle instead, with the same results.

With ``rates`` (a run with feedforward, docs/SPEC.md section 21) the link speeds ṙ_i(t) (cm/s)
are tabulated too: central differences of r_i at the control period (one-sided at the two ends),
zero once the trajectory is over (the reference is held there).
"""
from __future__ import annotations

import time

import numpy as np

from ..model.geometry import Geometry
from ..model.kinematics import inverse_kinematics, inverse_kinematics_batch

__all__ = ["TrajectoryReference", "TABLE_MAX_PERIODS", "link_rates"]

#: The most control periods tabulated (two (M, 6) float tables: about 35 MB at this size).
TABLE_MAX_PERIODS = 360_000
#: Poses per batch: short enough that the thread building the table never holds the GIL for
#: long (it runs beside the control loop's thread).
CHUNK = 256


class TrajectoryReference:
    """``at(n)``: the pose (cm, rad) and r (cm) n control periods into the running phase."""

    def __init__(self, trajectory, geom: Geometry, retracted_cm: float, dt: float,
                 max_periods: int = TABLE_MAX_PERIODS, rates: bool = False):
        self.trajectory = trajectory
        self.geom = geom
        self.retracted = retracted_cm
        self.dt = dt
        self.poses: np.ndarray | None = None
        self.r: np.ndarray | None = None
        self.rdot: np.ndarray | None = None
        self.rates = rates
        if trajectory.duration / dt + 2 <= max_periods:
            times, poses = trajectory.sampled(dt)   # t = n·dt up to the duration, which is always last
            r = np.empty_like(poses)
            for i in range(0, poses.shape[0], CHUNK):
                r[i:i + CHUNK] = inverse_kinematics_batch(geom, poses[i:i + CHUNK])
                time.sleep(0)   # the caller's thread hands the GIL to the control loop between chunks
            r -= retracted_cm
            poses.setflags(write=False)
            r.setflags(write=False)
            self.poses, self.r = poses, r
            if rates:
                rdot = link_rates(r, times)
                rdot.setflags(write=False)
                self.rdot = rdot

    @property
    def tabulated(self) -> bool:
        return self.poses is not None

    def at(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Pose and r at trajectory time n·dt (n >= 0), the last pose once the trajectory is over."""
        poses = self.poses
        if poses is not None:
            i = n if n < poses.shape[0] else poses.shape[0] - 1
            return poses[i], self.r[i]
        traj = self.trajectory
        pose = np.asarray(traj.pose_at(min(max(n * self.dt, 0.0), traj.duration)), dtype=float)
        return pose, inverse_kinematics(self.geom, pose) - self.retracted

    def rate(self, n: int) -> np.ndarray:
        """ṙ (cm/s, shape (6,)) at trajectory time n·dt (n >= 0): zero once the trajectory is over.
        Only for a reference built with ``rates``."""
        rdot = self.rdot
        if rdot is not None:
            return rdot[n] if n < rdot.shape[0] else _REST
        traj, dt = self.trajectory, self.dt
        last = int(round(traj.duration / dt))
        if n > last:
            return _REST
        times = [max(n - 1, 0) * dt, min(n + 1, last) * dt]
        times = [min(t, traj.duration) for t in times]
        ends = [inverse_kinematics(self.geom, np.asarray(traj.pose_at(t), dtype=float)) for t in times]
        return (ends[1] - ends[0]) / (times[1] - times[0]) if times[1] > times[0] else _REST


def link_rates(r: np.ndarray, times) -> np.ndarray:
    """ṙ (cm/s, shape like r (M, 6)) of r_i sampled at ``times`` (s; (M,), or one period dt):
    central differences, one-sided at the ends (all zero for a single sample)."""
    if r.shape[0] < 2:
        return np.zeros_like(r)
    return np.gradient(r, times, axis=0, edge_order=1)


_REST = np.zeros(6)
_REST.setflags(write=False)
