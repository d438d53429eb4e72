"""Static link forces, eq. (17)-(33), D, p and cond(D) (docs/SPEC.md section 7).

Sources: "paper" (Hsu & Fong 2001), "SPEC" (docs/SPEC.md), "closed form" (derived in the test), "property"
(hypothesis over the workspace), "regression" (a value computed once by an independent solve, and
cross-checked here by an independent solve).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.workspace import PROPERTY, workspace_poses  # the property-test workspace

from control_core.config import load_config
from control_core.errors import NonFiniteInput, PayloadError, SingularConfiguration
from control_core.model.kinematics import Geometry, inverse_kinematics, link_vectors, rotation_matrix
from control_core.model.statics import (COND_SOLVE_LIMIT, Payload, PointMass, StaticsModel, balanced_payload,
                                  equilibrium_residual, force_system, static_forces, static_forces_batch,
                                  unbalanced_payload)

CFG = load_config()
GEOM = Geometry.from_config(CFG)
BALANCED = StaticsModel.build(CFG, GEOM, balanced_payload(150.0))
UNBALANCED = StaticsModel.build(CFG, GEOM, unbalanced_payload(GEOM))
E_Z = np.array([0.0, 0.0, 1.0])

point_masses = st.builds(lambda w, x, y, z: PointMass(w, (x, y, z)),
                         st.floats(1.0, 200.0), st.floats(-56.0, 56.0), st.floats(-56.0, 56.0), st.floats(0.0, 60.0))
payloads = st.lists(point_masses, max_size=3).map(lambda ms: Payload(tuple(ms)))


# ----------------------------------------------------------------------------- an independent statics

def _link_forces_in_b(model: StaticsModel, q: np.ndarray, f_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Full force vectors of the platform on each link in {B}, without the link frames {J_i}.

    Closed form: the link's moment equilibrium about B_i, l i × f + (l/2) i × (−w e_z) = 0, says
    f − (w/2) e_z is parallel to i, so f = f_ix i + (w/2)(e_z − (e_z·i) i). Returns (forces (6, 3)
    kgf, platform joints in {B} (6, 3) cm)."""
    R = rotation_matrix(q[3], q[4], q[5])
    joints = q[:3] + GEOM.P @ R.T
    v = joints - GEOM.B
    i = v / np.linalg.norm(v, axis=1)[:, None]
    transverse = 0.5 * model.link_weight * (E_Z - i[:, 2:3] * i)
    return f_p[:, None] * i + transverse, joints


def _independent_residuals(model: StaticsModel, q: np.ndarray, f_p: np.ndarray):
    """Net force and net moment about the base origin O_B on the platform, and the largest link
    moment about its B_i, all in {B}. Independent of D, p, the frames {J_i} and the moment point
    of (28)."""
    forces, joints = _link_forces_in_b(model, q, f_p)
    R = rotation_matrix(q[3], q[4], q[5])
    com = q[:3] + R @ model.com
    weight = -model.total_weight * E_Z
    net_force = -forces.sum(axis=0) + weight
    net_moment = np.cross(joints, -forces).sum(axis=0) + np.cross(com, weight)
    v = joints - GEOM.B
    link_moment = np.cross(v, forces) + np.cross(0.5 * v, -model.link_weight * E_Z)
    return net_force, net_moment, np.abs(link_moment).max()


def _independent_solve(model: StaticsModel, q: np.ndarray) -> np.ndarray:
    """f_P_ix from force and moment balance about O_B in {B} (a different 6×6 system than D)."""
    R = rotation_matrix(q[3], q[4], q[5])
    joints = q[:3] + GEOM.P @ R.T
    v = joints - GEOM.B
    i = v / np.linalg.norm(v, axis=1)[:, None]
    t = 0.5 * model.link_weight * (E_Z - i[:, 2:3] * i)
    com = q[:3] + R @ model.com
    W = model.total_weight * E_Z
    A = np.vstack([i.T, np.cross(joints, i).T])
    b = -np.concatenate([t.sum(axis=0) + W, np.cross(joints, t).sum(axis=0) + np.cross(com, W)])
    return np.linalg.solve(A, b)


# ----------------------------------------------------------------------------- the paper's numbers

def test_paper_balanced_force_at_z80():
    """Paper, after (49): f_P_ix = −57.4245 kgf for every link at [0 0 80 0 0 0], 150 kgf at O_P
    (platform 150 kgf, links 25 kgf). docs/SPEC.md section 7: negative in compression."""
    res = static_forces(BALANCED, np.array([0, 0, 80.0, 0, 0, 0]))
    np.testing.assert_allclose(res.f_p, -57.4245, atol=5e-5)


def test_paper_balanced_force_at_z90():
    """Paper, after (52): f_P_ix = −55.94 kgf for every link at [0 0 90 0 0 0], 150 kgf at O_P."""
    res = static_forces(BALANCED, np.array([0, 0, 90.0, 0, 0, 0]))
    np.testing.assert_allclose(res.f_p, -55.94, atol=5e-3)


def test_paper_unbalanced_payload_link6_carries_the_largest_force_at_z80():
    """Paper, Experiment 1: with 150 kgf at P_1, link 6 (not link 1) withstands the largest
    (compressive) force."""
    f = static_forces(UNBALANCED, np.array([0, 0, 80.0, 0, 0, 0])).f_p
    assert int(np.argmin(f)) == 5
    assert f[5] < 0


def test_paper_unbalanced_payload_link6_largest_along_experiment1():
    """Paper, Experiment 1 (48): along z = 65..95 cm (zero rotation) link 6 carries the largest
    compressive force at every sample, single and batched."""
    q = np.array([[0, 0, z, 0, 0, 0] for z in np.linspace(65.0, 95.0, 61)])
    batch = static_forces_batch(UNBALANCED, q)
    assert np.all(np.argmin(batch.f_p, axis=1) == 5)
    for pose in q[::10]:
        assert int(np.argmin(static_forces(UNBALANCED, pose).f_p)) == 5


def test_regression_unbalanced_forces_at_z80():
    """Regression (a value computed once) cross-checked by the independent solve about
    O_B: f = [−112.45, −23.72, −67.95, −20.74, 8.13, −127.81] kgf, cond(D) ≈ 203."""
    q = np.array([0, 0, 80.0, 0, 0, 0])
    res = static_forces(UNBALANCED, q)
    np.testing.assert_allclose(res.f_p, [-112.45, -23.72, -67.95, -20.74, 8.13, -127.81], atol=5e-3)
    np.testing.assert_allclose(res.f_p, _independent_solve(UNBALANCED, q), rtol=1e-10, atol=1e-10)
    assert 202 < res.cond < 203


@given(st.floats(30.0, 200.0))
@settings(max_examples=50, deadline=None)
def test_balanced_symmetric_force_closed_form(z):
    """Closed form: at [0 0 z 0 0 0] with a balanced load every link carries
    f = −(W + 3 w_i h²)·l/(6 z), h² = 1 − (z/l)² (vertical force balance with the link
    transverse forces ½ w_i h, eq. (27))."""
    lengths = inverse_kinematics(GEOM, np.array([0, 0, z, 0, 0, 0]))
    l = lengths[0]
    h2 = 1.0 - (z / l) ** 2
    expected = -(300.0 + 3 * 25.0 * h2) * l / (6 * z)
    np.testing.assert_allclose(static_forces(BALANCED, np.array([0, 0, z, 0, 0, 0])).f_p, expected, rtol=1e-12)


def test_payload_centre_of_mass_moves_towards_p1():
    """Closed form: 150 kgf platform (centre at O_P) + 150 kgf at P_1 → 300 kgf at P_1 / 2."""
    total, com = unbalanced_payload(GEOM).centre_of_mass(150.0)
    assert total == 300.0
    np.testing.assert_allclose(com, GEOM.P[0] / 2, atol=1e-13)
    np.testing.assert_allclose(UNBALANCED.arms, GEOM.P - GEOM.P[0] / 2, atol=1e-13)


# ----------------------------------------------------------------------------- equilibrium properties

@given(workspace_poses, payloads)
@settings(PROPERTY)
def test_forces_satisfy_equilibrium(q, payload):
    """Property: f_P = D⁻¹p satisfies the platform's force and moment equilibrium to 1e-9
    relative, by statics.equilibrium_residual (in {B}, about the centre of mass) and by the
    independent check above (about O_B, link frames not used, link moment equilibrium too)."""
    model = StaticsModel.build(CFG, GEOM, payload)
    res = static_forces(model, q)
    scale_f = model.total_weight + np.abs(res.f_p).max()
    scale_m = scale_f * 200.0  # no arm in {B} exceeds 200 cm in this workspace
    force, moment = equilibrium_residual(model, q, res.f_p)
    assert np.abs(force).max() <= 1e-9 * scale_f
    assert np.abs(moment).max() <= 1e-9 * scale_m
    net_force, net_moment, link_moment = _independent_residuals(model, q, res.f_p)
    assert np.abs(net_force).max() <= 1e-9 * scale_f
    assert np.abs(net_moment).max() <= 1e-9 * scale_m
    assert link_moment <= 1e-9 * scale_m


@given(workspace_poses, payloads)
@settings(PROPERTY, max_examples=80)
def test_forces_equal_the_independent_solve(q, payload):
    """Property: D⁻¹p (moments about the centre of mass in {P}) equals the solve of force and
    moment balance about O_B in {B} (the solution does not depend on the moment point; docs/SPEC.md section 7)."""
    model = StaticsModel.build(CFG, GEOM, payload)
    f = static_forces(model, q).f_p
    np.testing.assert_allclose(f, _independent_solve(model, q), rtol=1e-9, atol=1e-9 * np.abs(f).max())


def test_equilibrium_residual_detects_wrong_forces():
    """Property: the residual check can fail; forces off by 1 kgf on one link leave a net force."""
    q = np.array([1.0, 2.0, 85.0, 0.02, -0.03, 0.01])
    f = static_forces(UNBALANCED, q).f_p.copy()
    f[2] += 1.0
    force, moment = equilibrium_residual(UNBALANCED, q, f)
    assert np.abs(force).max() > 0.1


@given(st.lists(workspace_poses, min_size=1, max_size=6), payloads)
@settings(PROPERTY, max_examples=60)
def test_batched_statics_equal_single(poses, payload):
    """Property: static_forces_batch equals static_forces pose by pose (forces, cond, lengths)."""
    model = StaticsModel.build(CFG, GEOM, payload)
    q = np.array(poses)
    batch = static_forces_batch(model, q)
    assert batch.f_p.shape == (len(poses), 6) and batch.cond.shape == (len(poses),)
    for k, pose in enumerate(q):
        single = static_forces(model, pose)
        np.testing.assert_allclose(batch.f_p[k], single.f_p, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(batch.cond[k], single.cond, rtol=1e-10)
        np.testing.assert_allclose(batch.lengths[k], inverse_kinematics(GEOM, pose), rtol=1e-14)


def test_static_result_holds_d_p_and_the_2_norm_condition_number():
    """docs/SPEC.md section 7: cond(D) is the 2-norm condition number of D (33); D f = p (31)."""
    q = np.array([3.0, -4.0, 90.0, 0.05, 0.08, -0.06])
    res = static_forces(UNBALANCED, q)
    assert res.D.shape == (6, 6) and res.p.shape == (6,) and res.f_p.shape == (6,)
    np.testing.assert_allclose(res.D @ res.f_p, res.p, atol=1e-10)
    s = np.linalg.svd(res.D, compute_uv=False)
    np.testing.assert_allclose(res.cond, s[0] / s[-1], rtol=1e-10)
    D, p = force_system(UNBALANCED, q)
    np.testing.assert_allclose(D, res.D, atol=1e-13)
    np.testing.assert_allclose(p, res.p, atol=1e-12)


def test_force_matrix_columns_follow_eq33():
    """docs/SPEC.md section 7, eq. (33): column i of D is [−(a_i×t_i)_z, −(a_i×t_i)_y, −(a_i×t_i)_x, −i_i],
    t_i = Rᵀ i_i, a_i the arm from the centre of mass to P_i in {P}; p[3:] is the transverse link
    forces plus the weight."""
    q = np.array([-2.0, 5.0, 95.0, -0.1, 0.04, 0.09])
    R = rotation_matrix(q[3], q[4], q[5])
    v = link_vectors(GEOM, q)
    i = v / np.linalg.norm(v, axis=1)[:, None]
    D, p = force_system(UNBALANCED, q)
    for k in range(6):
        m = np.cross(UNBALANCED.arms[k], R.T @ i[k])
        np.testing.assert_allclose(D[:, k], [-m[2], -m[1], -m[0], -i[k, 0], -i[k, 1], -i[k, 2]], atol=1e-12)
    transverse = 0.5 * 25.0 * (E_Z - i[:, 2:3] * i)
    np.testing.assert_allclose(p[3:], transverse.sum(axis=0) + [0, 0, 300.0], atol=1e-11)


def test_normal_cond_range_in_the_paper_workspace():
    """Regression (normal cond(D) is 150-300 on this platform, the default halt is 1000): along the
    paper's Experiment 1 cond(D) stays within 100-300 for both payloads (127 at z = 65, balanced)."""
    q = np.array([[0, 0, z, 0, 0, 0] for z in np.linspace(65.0, 95.0, 31)])
    for model in (BALANCED, UNBALANCED):
        cond = static_forces_batch(model, q).cond
        assert np.all((cond > 100) & (cond < 300))


# ----------------------------------------------------------------------------- singular and bad input

SINGULAR_POSE = np.array([0.0, 0.0, 80.0, math.pi / 2, 0.0, 0.0])


def test_singular_force_matrix_raises_with_cond():
    """Property: at yaw 90° (z = 80 cm) D is singular (det D changes sign there; cond ~1e18):
    static_forces raises SingularConfiguration carrying cond instead of returning garbage."""
    with pytest.raises(SingularConfiguration, match="singular") as info:
        static_forces(BALANCED, SINGULAR_POSE)
    assert info.value.cond > COND_SOLVE_LIMIT


def test_singular_pose_is_reported_in_a_batch():
    """Property: the batched statics report a singular pose (cond above the limit, NaN forces)
    and still solve the others."""
    q = np.array([[0, 0, 80.0, 0, 0, 0], SINGULAR_POSE, [0, 0, 90.0, 0, 0, 0]])
    batch = static_forces_batch(BALANCED, q)
    assert not batch.cond[1] < COND_SOLVE_LIMIT
    assert np.all(np.isnan(batch.f_p[1]))
    np.testing.assert_allclose(batch.f_p[0], -57.4245, atol=5e-5)
    np.testing.assert_allclose(batch.f_p[2], -55.9407, atol=5e-5)


def test_cond_grows_towards_the_singularity():
    """Property: cond(D) rises monotonically as the yaw approaches the singular 90°."""
    conds = [static_forces(BALANCED, np.array([0, 0, 80.0, math.radians(a), 0, 0])).cond for a in (60, 75, 85, 89)]
    assert all(a < b for a, b in zip(conds, conds[1:]))
    assert conds[-1] > 1000


def test_vertical_link_has_well_defined_forces():
    """Closed form: when link 1 is vertical its frame {J_1} (18) is undefined, but its transverse
    force ½ w_1 k_1z k_1 = ½ w_1 (k_B − i_1z i_1) is zero; the forces are finite, satisfy
    equilibrium (the independent check, which needs no link frames), and the batch agrees."""
    p_xy = GEOM.B[0, :2] - GEOM.P[0, :2]
    q = np.array([p_xy[0], p_xy[1], 85.0, 0, 0, 0])
    v = link_vectors(GEOM, q)
    assert np.allclose(v[0, :2], 0, atol=1e-12)
    res = static_forces(UNBALANCED, q)
    assert np.all(np.isfinite(res.f_p))
    net_force, net_moment, link_moment = _independent_residuals(UNBALANCED, q, res.f_p)
    assert np.abs(net_force).max() < 1e-9 * 300 and np.abs(net_moment).max() < 1e-7
    batch = static_forces_batch(UNBALANCED, np.array([q]))
    np.testing.assert_allclose(batch.f_p[0], res.f_p, rtol=1e-10)


@pytest.mark.parametrize("field,name", list(enumerate(["x", "y", "z", "alpha", "beta", "gamma"])))
def test_non_finite_pose_names_the_field(field, name):
    """Bad input: a NaN/inf pose component raises NonFiniteInput naming the field, single and batched."""
    q = np.array([0, 0, 80.0, 0, 0, 0])
    q[field] = math.nan
    with pytest.raises(NonFiniteInput, match=rf"\b{name}\b"):
        static_forces(BALANCED, q)
    qs = np.tile([0, 0, 80.0, 0, 0, 0], (4, 1))
    qs[2, field] = math.inf
    with pytest.raises(NonFiniteInput, match=rf"pose 2.*\b{name}\b"):
        static_forces_batch(BALANCED, qs)


# ----------------------------------------------------------------------------- payload documents

def test_payload_document_round_trip():
    """docs/API.md payload document: {"masses": [{"weight_kgf", "position_cm"}]} parses and round-trips."""
    doc = {"masses": [{"weight_kgf": 150.0, "position_cm": [52.6, 19.2, 0.0]},
                      {"weight_kgf": 20, "position_cm": [0, 0, 10]}]}
    payload = Payload.from_document(doc)
    assert payload.weight == 170.0
    assert payload.masses[1] == PointMass(20.0, (0.0, 0.0, 10.0))
    assert Payload.from_document(payload.to_document()) == payload
    assert Payload.from_document(None) == Payload() and Payload().weight == 0.0


def test_bare_platform_model():
    """Closed form: without payload the total weight is the platform's 150 kgf at O_P."""
    model = StaticsModel.build(CFG, GEOM, Payload())
    assert model.total_weight == 150.0
    np.testing.assert_array_equal(model.com, [0, 0, 0])


@pytest.mark.parametrize("doc,where", [
    ([], "masses"),
    ({}, "masses"),
    ({"masses": {}}, "list"),
    ({"masses": [3]}, "mass 0"),
    ({"masses": [{"weight_kgf": 0, "position_cm": [0, 0, 0]}]}, "mass 0: weight_kgf"),
    ({"masses": [{"weight_kgf": 10, "position_cm": [0, 0, 0]},
                 {"weight_kgf": -5, "position_cm": [0, 0, 0]}]}, "mass 1: weight_kgf"),
    ({"masses": [{"weight_kgf": math.nan, "position_cm": [0, 0, 0]}]}, "weight_kgf"),
    ({"masses": [{"weight_kgf": True, "position_cm": [0, 0, 0]}]}, "weight_kgf"),
    ({"masses": [{"weight_kgf": "10", "position_cm": [0, 0, 0]}]}, "weight_kgf"),
    ({"masses": [{"weight_kgf": 10, "position_cm": [0, 0]}]}, "position_cm"),
    ({"masses": [{"weight_kgf": 10, "position_cm": [0, math.inf, 0]}]}, "position_cm"),
    ({"masses": [{"weight_kgf": 10}]}, "position_cm"),
])
def test_malformed_payload_documents_are_refused(doc, where):
    """Bad input: each malformed payload document raises PayloadError naming the mass and field."""
    with pytest.raises(PayloadError, match=where):
        Payload.from_document(doc)
