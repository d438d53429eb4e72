"""The pose's fields defined once (control_core.model.pose) and everything that spells them out taking
them from there: records, run metrics, trajectories, stream datagrams, the API models, the 3D view."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.model import geometry, pose

from control_core.runtime import loop, records, metrics as run_metrics

from control_core.planning import stream_format, trajectory
from control_core.config import load_config
from server.api.models.common import POSE_FIELD_TEXT, Pose
from server.viewer.frames import pose_from_document


def test_the_fields_and_units_are_the_ones_everywhere():
    assert pose.POSE_FIELDS == ("x", "y", "z", "alpha", "beta", "gamma")
    for other in (loop.POSE_NAMES, records.POSE_NAMES, run_metrics.POSE_NAMES, geometry.POSE_FIELDS,
                  stream_format.POSE_FIELDS, trajectory.FIELDS[1:], tuple(Pose.model_fields)):
        assert tuple(other) == pose.POSE_FIELDS
    assert records.LOG_COLUMNS[-8:] == tuple(f"{p}_{pose.POSE_UNITS[p]}" for p in pose.POSE_FIELDS) + ("cond", "calibration")
    assert tuple(POSE_FIELD_TEXT) == pose.POSE_FIELDS
    assert all(text.endswith(", " + pose.POSE_UNITS[name]) for name, text in POSE_FIELD_TEXT.items())
    assert set(pose.POSE_UNITS.values()) == {"cm", "deg"} and set(pose.CORE_UNITS.values()) == {"cm", "rad"}
    assert tuple(load_config().stream.fields) == pose.POSE_FIELDS


def test_dict_and_array_conversions_are_inverse():
    q = np.array([1.5, -2.0, 80.0, math.radians(10), math.radians(-5), math.radians(30)])
    d = pose.pose_to_dict(q)
    assert d == pytest.approx({"x": 1.5, "y": -2.0, "z": 80.0, "alpha": 10.0, "beta": -5.0, "gamma": 30.0})
    assert np.allclose(pose.pose_from_dict(d), q)
    assert np.allclose(pose.pose_from_api([1.5, -2.0, 80.0, 10, -5, 30]), q)
    assert np.allclose(pose.pose_to_api(np.vstack([q, q])), [[1.5, -2.0, 80.0, 10, -5, 30]] * 2)
    assert pose.pose_to_dict(None) is None
    with pytest.raises(KeyError):
        pose.pose_from_dict({k: 0.0 for k in pose.POSE_FIELDS if k != "beta"})


def test_a_trajectory_document_round_trips_through_the_fields():
    traj = trajectory.preset("experiment1")
    doc = traj.to_document()
    assert tuple(doc["samples"][0]) == trajectory.FIELDS
    again = trajectory.parse_document(doc)
    assert np.allclose(again.poses, traj.poses) and np.allclose(again.t, traj.t)


def test_the_3d_view_reads_a_pose_document_or_nothing():
    assert np.allclose(pose_from_document({"x": 0, "y": 0, "z": 80, "alpha": 90, "beta": 0, "gamma": 0}),
                       [0, 0, 80, math.pi / 2, 0, 0])
    assert pose_from_document({"x": 0, "y": 0, "z": 80, "alpha": 90, "beta": 0}) is None
    assert pose_from_document({"x": 0, "y": 0, "z": float("nan"), "alpha": 0, "beta": 0, "gamma": 0}) is None
    assert pose_from_document(None) is None
