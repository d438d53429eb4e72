"""The reachable volume's boundary (control_core/safety/reach.py, docs/SPEC.md section 14c):
the ray march against closed forms (a ball; the level platform's heights at the stroke's ends)
and its defining property (every boundary point admissible, a point one bracket further out not,
the neutral pose inside)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.config import load_config
from control_core.model.kinematics import Geometry, inverse_kinematics, length_range
from control_core.model.statics import Payload, unbalanced_payload
from control_core.safety.reach import admissible_poses, ray_radii, reach_shell, sphere_grid
from server.viewer.scene import platform_height_range


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def geom(cfg):
    return Geometry.from_config(cfg)


def _neutral(cfg):
    return np.array(cfg.motion.neutral_pose[:3], float)


def _stroke(cfg):
    return cfg.links.max_length_cm - cfg.links.min_length_cm


@pytest.mark.parametrize("k", [0, 1, 3])
def test_the_sphere_grid_is_a_closed_outward_unit_mesh(k):
    """Icosahedron subdivided k times: 10·4^k + 2 unit vertices, 20·4^k triangles, Euler V − E + F = 2,
    every edge shared by two triangles, every normal pointing away from the centre."""
    v, f = sphere_grid(k)
    assert len(v) == 10 * 4 ** k + 2 and len(f) == 20 * 4 ** k
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    edges = {}
    for tri in f:
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            edges[(min(a, b), max(a, b))] = edges.get((min(a, b), max(a, b)), 0) + 1
    assert set(edges.values()) == {2} and len(v) - len(edges) + len(f) == 2
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert (np.einsum("ij,ij->i", normals, v[f].mean(axis=1)) > 0).all()


def test_the_ray_march_finds_a_balls_radius_within_its_bracket():
    """Closed form: the set |p − c| < R seen from c has radius R in every direction."""
    centre = np.array([1.0, -2.0, 3.0])
    dirs, _ = sphere_grid(2)
    radius, capped, bracket = ray_radii(lambda p: np.linalg.norm(p - centre, axis=1) < 17.0, centre, dirs, 40.0)
    assert not capped.any()
    assert (radius < 17.0).all() and (radius + bracket >= 17.0).all()


def test_a_set_wider_than_the_search_radius_is_reported_capped_not_clipped():
    centre = np.zeros(3)
    dirs, _ = sphere_grid(1)
    radius, capped, _ = ray_radii(lambda p: np.abs(p[:, 2]) < 5.0, centre, dirs, 30.0)
    horizontal = np.abs(dirs[:, 2]) < 5.0 / 30.0
    assert (capped == horizontal).all()
    np.testing.assert_allclose(radius[capped], 30.0)


def test_straight_up_and_down_the_stroke_ends_the_volume_at_the_level_platforms_closed_form_heights(cfg, geom):
    """Level platform on the z axis, bare platform, a threshold that cannot bind: the volume ends
    where the longest link reaches max length (up) and the shortest min length (down),
    z = sqrt(l² − h_i²) with h_i the horizontal joint offsets (the tolerance widens both ends)."""
    tol = cfg.links.length_tolerance_cm
    lo_z, hi_z = platform_height_range(geom, cfg.links.min_length_cm - tol, cfg.links.max_length_cm + tol)
    centre = _neutral(cfg)

    def ok(points):
        poses = np.column_stack([points, np.zeros((len(points), 3))])
        return admissible_poses(cfg, geom, Payload(), poses, 1e12)

    radius, capped, bracket = ray_radii(ok, centre, np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]), 1.5 * _stroke(cfg))
    assert not capped.any()
    assert centre[2] + radius[0] == pytest.approx(hi_z, abs=bracket)
    assert centre[2] - radius[1] == pytest.approx(lo_z, abs=bracket)


@pytest.mark.parametrize("payload_name", ["bare", "unbalanced"])
@pytest.mark.parametrize("angles_deg", [(0.0, 0.0, 0.0), (10.0, -6.0, 4.0)])
def test_every_boundary_point_is_reachable_and_one_bracket_beyond_is_not(cfg, geom, payload_name, angles_deg):
    """The defining property: each vertex admissible (stroke, cond(D) < cond_halt, margins > 0),
    the point one bracket further out along its ray not; the neutral position inside."""
    payload = Payload() if payload_name == "bare" else unbalanced_payload(geom)
    angles = np.radians(angles_deg)
    cond_halt = cfg.safety.cond_halt
    shell = reach_shell(cfg, geom, payload, _neutral(cfg), angles, cond_halt, 1.5 * _stroke(cfg), subdivisions=2)
    assert not shell.capped.any() and (shell.radius_cm > 0).all()

    def poses(points):
        return np.column_stack([points, np.tile(angles, (len(points), 1))])

    assert admissible_poses(cfg, geom, payload, poses(_neutral(cfg)[None]), cond_halt).all()
    assert admissible_poses(cfg, geom, payload, poses(shell.vertices_cm), cond_halt).all()
    beyond = shell.centre_cm + (shell.radius_cm + 1.01 * shell.bracket_cm)[:, None] * shell.directions
    assert not admissible_poses(cfg, geom, payload, poses(beyond), cond_halt).any()
    lo, hi = length_range(cfg.links)
    lengths = np.array([inverse_kinematics(geom, q) for q in poses(shell.vertices_cm)])
    assert lengths.min() >= lo and lengths.max() <= hi


def test_the_payload_shrinks_the_volume(cfg, geom):
    """The paper's unbalanced 150 kgf payload uses load margin: no ray goes further than bare."""
    args = (_neutral(cfg), np.zeros(3), cfg.safety.cond_halt, 1.5 * _stroke(cfg), 2)
    bare = reach_shell(cfg, geom, Payload(), *args)
    loaded = reach_shell(cfg, geom, unbalanced_payload(geom), *args)
    assert (loaded.radius_cm <= bare.radius_cm + bare.bracket_cm).all()
    assert loaded.radius_cm.sum() < bare.radius_cm.sum()


@pytest.mark.parametrize("centre, angles, radius, sub, needle", [
    ([0.0, 0.0, 300.0], [0.0, 0.0, 0.0], 50.0, 2, "not admissible"),
    ([0.0, math.nan, 90.0], [0.0, 0.0, 0.0], 50.0, 2, "finite"),
    ([0.0, 0.0, 90.0], [0.0, 0.0, 0.0], -1.0, 2, "max_radius_cm"),
    ([0.0, 0.0, 90.0], [0.0, 0.0, 0.0], 50.0, 9, "subdivisions"),
])
def test_bad_arguments_are_refused_with_what_was_wrong(cfg, geom, centre, angles, radius, sub, needle):
    with pytest.raises(ValueError, match=needle):
        reach_shell(cfg, geom, None, centre, angles, cfg.safety.cond_halt, radius, sub)
