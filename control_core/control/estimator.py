"""The on-line pose estimator: orientation from the gyros, full FK or a fusion, position by half-FK.

- ``gyro`` (the paper): the body rates integrated, eq. (37), the bias of the initial test removed;
  position by the half forward kinematics (9)-(16) at that orientation.
- ``fk``: full forward kinematics on the six lengths (Newton from the previous pose): no drift.
- ``fusion``: the gyro orientation pulled towards the FK one by ``control.fusion_gain`` per cycle.

When no run or motion drives the valves (idle, done, halted, parked), full FK keeps the estimate
without gyro drift; a motion (park, move, hold, stream) has no initial test, so no gyro bias: its
orientation is full FK too. The first estimate (at start and after a reset) is full FK from the
nominal pose.
"""
from __future__ import annotations

import numpy as np

from ..config import Config
from ..hardware.interface import SensorFrame
from ..errors import ControlCoreError, ForwardKinematicsError, WorkspaceError
from ..model.geometry import Geometry, rotation_matrix
from ..model.kinematics import HalfForwardKinematics, forward_kinematics
from ..model.orientation import GyroOrientation

__all__ = ["PoseEstimator", "NOMINAL_POSE", "SOURCES"]

#: The pose assumed before the first estimate, cm/rad (the Newton start of the first full FK).
NOMINAL_POSE = (0.0, 0.0, 80.0, 0.0, 0.0, 0.0)
SOURCES = ("gyro", "fk", "fusion")


class PoseEstimator:
    """The platform's estimated pose (cm, rad) from one cycle's frame and link lengths."""

    def __init__(self, cfg: Config, geom: Geometry, dt: float):
        self.geom = geom
        self.half_fk = HalfForwardKinematics(geom)
        self.gyro = GyroOrientation(cfg.sensors)
        self.source = cfg.control.orientation_source
        if self.source not in SOURCES:
            raise ValueError(f"orientation source must be one of {SOURCES}, got {self.source!r}")
        self.fusion_gain = cfg.control.fusion_gain
        self.dt = dt
        self.pose = np.array(NOMINAL_POSE)
        self.known = False

    def reset(self) -> None:
        """Start afresh: the next estimate is full FK from the last (finite) pose."""
        self.known = False
        if not np.all(np.isfinite(self.pose)):
            self.pose = np.array(NOMINAL_POSE)

    def start_bias(self) -> None:
        """A run's initial test begins: discard stale samples, no bias yet."""
        self.gyro.finish_initial_test()
        self.gyro.bias_v = np.zeros(3)

    def finish_bias(self) -> np.ndarray:
        """The initial test ends: the gyro bias (3,) V, averaged over its samples."""
        return self.gyro.finish_initial_test()

    def update(self, frame: SensorFrame, lengths: np.ndarray, mode: str) -> str | None:
        """One estimate; mode: "rest" (valves not driven: full FK, failures keep the pose), "bias"
        (the initial test: a bias sample, pose kept), "fk" (a motion) or "run" (the configured
        source). Returns the fault text when the pose cannot be estimated, else None."""
        if not self.known:
            return self._first(lengths)
        if mode == "bias":
            self.gyro.add_bias_sample(frame.gyro_v)
            return None
        if mode == "rest":
            try:
                self._full_fk(lengths)
            except ControlCoreError:
                pass
            return None
        source = "fk" if mode == "fk" else self.source
        try:
            if source == "fk":
                self._full_fk(lengths)
                return None
            angles = self.gyro.update(frame.gyro_v, self.dt)
            if source == "fusion":
                res = forward_kinematics(self.geom, lengths, guess=self.pose, max_iter=10)
                angles = angles + self.fusion_gain * (res.pose[3:] - angles)
                self.gyro.reset(angles)
            R = rotation_matrix(angles[0], angles[1], angles[2])
            pos = self.half_fk.position(lengths, R)
        except (WorkspaceError, ForwardKinematicsError) as exc:
            return f"pose estimate failed: {exc}"
        self.pose = np.concatenate([pos, angles])
        return None

    def _first(self, lengths: np.ndarray) -> str | None:
        try:
            res = forward_kinematics(self.geom, lengths, guess=self.pose)
        except ControlCoreError as exc:
            return f"cannot estimate the pose from the LVDTs: {exc}"
        self.pose = res.pose
        self.gyro.reset(res.pose[3:])
        self.known = True
        return None

    def _full_fk(self, lengths: np.ndarray) -> None:
        res = forward_kinematics(self.geom, lengths, guess=self.pose, max_iter=10)
        self.pose = res.pose
        self.gyro.reset(res.pose[3:])
