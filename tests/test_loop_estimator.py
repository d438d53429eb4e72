"""The pose estimator: full FK at first and at rest, the gyro bias during the initial test, the
configured source while a run drives the valves."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.interface import SensorFrame
from control_core.control.estimator import NOMINAL_POSE, PoseEstimator
from control_core.model.kinematics import Geometry, inverse_kinematics

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
POSE = np.array([1.0, -2.0, 70.0, 0.02, -0.03, 0.01])


def frame(gyro=(0.0, 0.0, 0.0)) -> SensorFrame:
    return SensorFrame(seq=1, timestamp=0.0, lvdt_v=np.zeros(6), gyro_v=np.asarray(gyro, float))


def test_the_first_estimate_is_full_fk_then_rest_keeps_tracking():
    est = PoseEstimator(CFG, GEOM, DT)
    assert not est.known
    assert est.update(frame(), inverse_kinematics(GEOM, POSE), "run") is None
    assert est.known
    np.testing.assert_allclose(est.pose, POSE, atol=1e-7)
    moved = POSE + np.array([0.5, 0, 1.0, 0, 0.01, 0])
    est.update(frame(), inverse_kinematics(GEOM, moved), "rest")
    np.testing.assert_allclose(est.pose, moved, atol=1e-7)


def test_the_initial_test_keeps_the_pose_and_averages_the_bias():
    est = PoseEstimator(CFG, GEOM, DT)
    lengths = inverse_kinematics(GEOM, POSE)
    est.update(frame(), lengths, "run")
    est.start_bias()
    for _ in range(10):
        assert est.update(frame((0.01, -0.02, 0.005)), lengths + 1.0, "bias") is None
    np.testing.assert_allclose(est.pose, POSE, atol=1e-7)
    np.testing.assert_allclose(est.finish_bias(), [0.01, -0.02, 0.005])


def test_the_gyro_source_integrates_and_half_fk_gives_the_position():
    est = PoseEstimator(CFG, GEOM, DT)
    est.update(frame(), inverse_kinematics(GEOM, POSE), "run")
    # zero rates (bias 0): the orientation stays, the position follows the lengths
    higher = POSE + np.array([0, 0, 2.0, 0, 0, 0])
    assert est.update(frame(), inverse_kinematics(GEOM, higher), "run") is None
    np.testing.assert_allclose(est.pose, higher, atol=1e-6)


def test_an_impossible_set_of_lengths_is_a_fault_named_and_reset_starts_afresh():
    est = PoseEstimator(CFG, GEOM, DT)
    msg = est.update(frame(), np.full(6, 1e4), "run")
    assert msg.startswith("cannot estimate the pose from the LVDTs")
    assert not est.known
    est.pose[:] = np.nan
    est.reset()
    np.testing.assert_array_equal(est.pose, NOMINAL_POSE)


def test_an_unknown_source_is_refused():
    cfg = CFG.model_copy(update={"control": CFG.control.model_copy(update={"orientation_source": "compass"})})
    with pytest.raises(ValueError, match="orientation source must be one of"):
        PoseEstimator(cfg, GEOM, DT)
