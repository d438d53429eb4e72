"""Scene geometry of the 3D view (server/viewer/scene.py): pure numpy, checked without viser."""
from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.config import load_config
from control_core.model.kinematics import Geometry, inverse_kinematics
from server.viewer import scene as sc
CFG = load_config()
GEOM = Geometry.from_config(CFG)


def test_scene_module_uses_numpy_and_the_core_only():
    """closed form: server/viewer/scene.py imports no viser, no server module, no I/O."""
    tree = ast.parse(Path(sc.__file__).read_text())
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            roots.add(node.module.split(".")[0])
    assert roots <= {"__future__", "math", "dataclasses", "numpy", "control_core"}, roots


def test_platform_height_range_is_the_level_workspace():
    """closed form, eq. (7): at the lowest level pose the shortest link is at min length, at the
    highest the longest link is at max length."""
    lo, hi = sc.platform_height_range(GEOM, CFG.links.min_length_cm, CFG.links.max_length_cm)
    l_lo = inverse_kinematics(GEOM, np.array([0, 0, lo, 0, 0, 0.0]))
    l_hi = inverse_kinematics(GEOM, np.array([0, 0, hi, 0, 0, 0.0]))
    assert l_lo.min() == pytest.approx(CFG.links.min_length_cm, abs=1e-9)
    assert l_hi.max() == pytest.approx(CFG.links.max_length_cm, abs=1e-9)
    # paper, Experiment 1: l_i = 74.68 cm (fully retracted) at z = 65 cm
    assert lo == pytest.approx(65.0, abs=0.01) and hi > lo + 40.0


@settings(max_examples=60, deadline=None)
@given(az=st.floats(-180, 180), el=st.floats(5, 80), fov=st.floats(20, 90), aspect=st.floats(0.5, 2.5),
       seed=st.integers(0, 1000))
def test_fit_camera_keeps_every_point_in_view_and_fills_it(az, el, fov, aspect, seed):
    """property: every point projects inside the frustum, and without the margin's slack (the
    camera `margin` times closer to the look-at point) one of them touches its edge exactly: the
    camera is as close as it can be."""
    pts = np.random.default_rng(seed).normal(size=(30, 3)) + [0.0, 0.0, 1.0]
    margin = 1.05
    fit = sc.fit_camera(pts, azimuth_deg=az, elevation_deg=el, fov_deg=fov, aspect=aspect, margin=margin)
    pos, look = np.array(fit.position), np.array(fit.look_at)
    tv = math.tan(math.radians(fov) / 2)

    def extents(camera: np.ndarray) -> np.ndarray:
        back = (camera - look) / np.linalg.norm(camera - look)
        right = np.cross([0, 0, 1.0], back)
        right /= np.linalg.norm(right)
        up = np.cross(back, right)
        rel = pts - camera
        depth = -(rel @ back)
        assert np.all(depth > 0)
        return np.maximum(np.abs(rel @ up) / (depth * tv), np.abs(rel @ right) / (depth * tv * aspect))

    assert extents(pos).max() <= 1.0 + 1e-9
    tight = look + (pos - look) / margin
    assert extents(tight).max() == pytest.approx(1.0, abs=1e-9)


def test_arrow_geometry_rules():
    """closed form: along the link, sign gives the way (compression towards B_i), length
    max(|f|·ARROW_M_PER_KGF, ARROW_MIN_M), none for 0 or NaN; labels beside the arrow centres."""
    q = np.array([2.0, -1.0, 85.0, 0.05, -0.03, 0.02])
    p = sc.platform_joints_in_base(GEOM, q)
    f = np.array([-127.8, 8.13, 0.0, np.nan, 0.2, -1e4])
    points, lengths, labels = sc.arrow_geometry(GEOM.B, p, f)
    d = (p - GEOM.B) / np.linalg.norm(p - GEOM.B, axis=1, keepdims=True)
    assert lengths.tolist() == pytest.approx([127.8 * 0.004, sc.ARROW_MIN_M, 0.0, 0.0, sc.ARROW_MIN_M, 40.0])
    for i in (0, 1, 4, 5):
        v = points[i, 1] - points[i, 0]
        assert np.linalg.norm(v) == pytest.approx(lengths[i])
        assert np.allclose(v / np.linalg.norm(v), np.sign(f[i]) * d[i])
    mid = 0.5 * (GEOM.B + p) * sc.SCENE_M_PER_CM
    centre = points.mean(axis=1)
    assert np.allclose(np.linalg.norm(centre - mid, axis=1), sc.ARROW_OFFSET_M)
    assert np.allclose(np.einsum("ij,ij->i", centre - mid, d), 0.0, atol=1e-12)       # beside, not along
    assert np.allclose(np.linalg.norm(labels - centre, axis=1), sc.LABEL_OFFSET_M)
    assert np.all(np.linalg.norm(labels[:, :2], axis=1) > np.linalg.norm(mid[:, :2], axis=1))   # outwards
    assert np.allclose(sc.force_label_positions(GEOM.B, p), labels)


def test_plate_mesh_is_a_closed_prism_in_metres():
    """closed form: 14 vertices, 24 faces; corners at R_B = 0.84 m; every edge shared by two faces."""
    v, f = sc.plate_mesh(GEOM.B, -0.04, 0.0)
    assert v.shape == (14, 3) and f.shape == (24, 3)
    assert np.allclose(np.linalg.norm(v[:6, :2], axis=1), 0.84)
    edges: dict[tuple[int, int], int] = {}
    for tri in f:
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            edges[tuple(sorted((int(a), int(b))))] = edges.get(tuple(sorted((int(a), int(b)))), 0) + 1
    assert set(edges.values()) == {2}
