"""A run's reference along its trajectory: the commanded pose and r_i(t) at each control period.

The running phase samples the trajectory at t = n·dt (n cycles since it began), held at the last
pose after the end. Those poses and their reference displacements r_i = l_i(pose) − retracted
length (eq. (7)) are computed once, batched, when the run is accepted (in the caller's thread,
in short chunks, outside the control cycle), so a cycle only looks them up. A trajectory with more periods than
:data:`TABLE_MAX_PERIODS` (memory) is evaluated cycle by cycle instead, with the same results.
"""
from __future__ import annotations

import time

import numpy as np

from ..model.geometry import Geometry
from ..model.kinematics import inverse_kinematics, inverse_kinematics_batch

__all__ = ["TrajectoryReference", "TABLE_MAX_PERIODS"]

#: The most control periods tabulated (two (M, 6) float tables: about 35 MB at this size).
TABLE_MAX_PERIODS = 360_000
#: Poses per batch: short enough that the thread building the table never holds the GIL for
#: long (it runs beside the control loop's thread).
CHUNK = 256


class TrajectoryReference:
    """``at(n)``: the pose (cm, rad) and r (cm) n control periods into the running phase."""

    def __init__(self, trajectory, geom: Geometry, retracted_cm: float, dt: float,
                 max_periods: int = TABLE_MAX_PERIODS):
        self.trajectory = trajectory
        self.geom = geom
        self.retracted = retracted_cm
        self.dt = dt
        self.poses: np.ndarray | None = None
        self.r: np.ndarray | None = None
        if trajectory.duration / dt + 2 <= max_periods:
            _, poses = trajectory.sampled(dt)   # t = n·dt up to the duration, which is always last
            r = np.empty_like(poses)
            for i in range(0, poses.shape[0], CHUNK):
                r[i:i + CHUNK] = inverse_kinematics_batch(geom, poses[i:i + CHUNK])
                time.sleep(0)   # the caller's thread hands the GIL to the control loop between chunks
            r -= retracted_cm
            poses.setflags(write=False)
            r.setflags(write=False)
            self.poses, self.r = poses, r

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
