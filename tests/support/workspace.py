"""Shared hypothesis pieces for the property tests: the property-test workspace (z 70..120 cm,
x, y within ±10 cm, angles within ±10°, every link length in range)."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from control_core.config import load_config
from control_core.errors import LinkLengthError
from control_core.model.kinematics import Geometry, check_lengths, inverse_kinematics

CFG = load_config()
GEOM = Geometry.from_config(CFG)

PROPERTY = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])


def reachable(q: np.ndarray) -> bool:
    """Every link length of pose q (cm, rad) within its range (± tolerance)."""
    try:
        check_lengths(inverse_kinematics(GEOM, q), CFG.links)
    except LinkLengthError:
        return False
    return True


_lin = st.floats(-10.0, 10.0)
#: An angle within ±10°, in radians.
small_angles = st.floats(-10.0, 10.0).map(math.radians)
workspace_poses = st.builds(lambda x, y, z, a, b, g: np.array([x, y, z, a, b, g]),
                            _lin, _lin, st.floats(70.0, 120.0), small_angles, small_angles, small_angles).filter(reachable)
