"""The pose's fields, defined once (docs/SPEC.md section 3).

A pose is the position of O_P in {B} and the Z-Y-X Euler angles: ``x, y, z`` in cm, then
``alpha`` (yaw about Z_B), ``beta`` (pitch), ``gamma`` (roll). At every interface (the API, the
documents, the logs, the configuration, streamed datagrams) the angles are in degrees; inside
the core a pose is a (6,) array in cm and radians. The conversions between the two are here, and
only here.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["POSE_FIELDS", "POSE_UNITS", "CORE_UNITS", "ANGLES", "pose_from_api", "pose_to_api",
           "pose_to_dict", "pose_from_dict"]

#: The pose's fields, in the order of a pose array.
POSE_FIELDS: tuple[str, ...] = ("x", "y", "z", "alpha", "beta", "gamma")
#: The unit of each field at the interfaces.
POSE_UNITS: dict[str, str] = {"x": "cm", "y": "cm", "z": "cm", "alpha": "deg", "beta": "deg", "gamma": "deg"}
#: The unit of each field inside the core.
CORE_UNITS: dict[str, str] = {"x": "cm", "y": "cm", "z": "cm", "alpha": "rad", "beta": "rad", "gamma": "rad"}
#: Where the angles are in a pose array.
ANGLES = slice(3, 6)


def pose_from_api(values) -> np.ndarray:
    """Six values in :data:`POSE_FIELDS` order at the interfaces' units (cm, deg) → a core pose
    (6,) in cm and rad (a new array)."""
    q = np.array(values, dtype=float)
    q[ANGLES] = np.radians(q[ANGLES])
    return q


def pose_to_api(q) -> np.ndarray:
    """A core pose (..., 6) in cm and rad → the same at the interfaces' units (cm, deg)."""
    out = np.array(q, dtype=float)
    out[..., ANGLES] = np.degrees(out[..., ANGLES])
    return out


def pose_to_dict(q: np.ndarray | None) -> dict | None:
    """Core pose (cm, rad) → API Pose dict (cm, degrees); None for None."""
    if q is None:
        return None
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]),
            "alpha": math.degrees(q[3]), "beta": math.degrees(q[4]), "gamma": math.degrees(q[5])}


def pose_from_dict(pose: dict) -> np.ndarray:
    """API Pose dict (cm, degrees) → core pose (cm, rad): the inverse of :func:`pose_to_dict`.
    KeyError for a missing field, TypeError/ValueError for one that is not a number."""
    return pose_from_api([pose[k] for k in POSE_FIELDS])
