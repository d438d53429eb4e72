"""Geometry, rotation, inverse and forward kinematics (docs/SPEC.md sections 2-6).

Sources are named in every test: "paper" (Hsu & Fong 2001, its text or Table 1), "SPEC" (the
restated equations in docs/SPEC.md), "closed form" (an independent derivation in the test) or
"property" (an invariant checked with hypothesis over the workspace).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.workspace import PROPERTY, small_angles, workspace_poses  # the property-test workspace

from control_core.config import load_config
from control_core.errors import (ControlCoreError, ForwardKinematicsError, LinkLengthError, NonFiniteInput,
                                 WorkspaceError)
from control_core.model.kinematics import (DEFAULT_GUESS, Geometry, HalfForwardKinematics, check_lengths,
                                     forward_kinematics, inverse_kinematics, inverse_kinematics_batch,
                                     joint_angles, length_jacobian, link_vectors, link_vectors_batch,
                                     rotation_matrices, rotation_matrix)

CFG = load_config()
GEOM = Geometry.from_config(CFG)
HALF = HalfForwardKinematics(GEOM)
FIELDS = ["x", "y", "z", "alpha", "beta", "gamma"]



def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _ry(b):
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _rx(g):
    c, s = math.cos(g), math.sin(g)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


# ----------------------------------------------------------------------------- geometry (2)-(4)

def test_joint_angles_match_spec_section_2():
    """docs/SPEC.md section 2 / paper eq. (2): Λ = 40, 80, 160, 200, 280, 320°, λ = 20, 100, 140, 220, 260, 340°."""
    big, small = joint_angles(CFG.geometry.theta_b_rad, CFG.geometry.theta_p_rad)
    np.testing.assert_allclose(np.degrees(big), [40, 80, 160, 200, 280, 320], atol=1e-12)
    np.testing.assert_allclose(np.degrees(small), [20, 100, 140, 220, 260, 340], atol=1e-12)


def test_joints_lie_on_their_circles_in_the_xy_plane():
    """Paper eq. (3), (4) with Table 1: |B_i| = R_B = 84 cm, |P_i| = R_P = 56 cm, z = 0."""
    np.testing.assert_allclose(np.linalg.norm(GEOM.B, axis=1), 84.0, rtol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(GEOM.P, axis=1), 56.0, rtol=1e-14)
    assert np.all(GEOM.B[:, 2] == 0) and np.all(GEOM.P[:, 2] == 0)
    assert GEOM.B.shape == GEOM.P.shape == (6, 3)


def test_geometry_arrays_are_read_only():
    """Property: the geometry is an immutable constant shared by every module."""
    with pytest.raises(ValueError):
        GEOM.B[0, 0] = 1.0


# ----------------------------------------------------------------------------- rotation (1)

@given(small_angles, small_angles, small_angles)
@settings(max_examples=200, deadline=None)
def test_rotation_is_orthonormal_and_matches_rz_ry_rx(a, b, g):
    """docs/SPEC.md section 3 (erratum of eq. (1)): R = Rz(α)·Ry(β)·Rx(γ), orthonormal with det 1."""
    R = rotation_matrix(a, b, g)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(R) - 1.0) < 1e-14
    np.testing.assert_allclose(R, _rz(a) @ _ry(b) @ _rx(g), atol=1e-15)


@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
@settings(max_examples=100, deadline=None)
def test_rotation_matches_rz_ry_rx_beyond_the_workspace(a, b, g):
    """docs/SPEC.md section 3: the Z-Y-X composition holds for any angles, not only small ones."""
    np.testing.assert_allclose(rotation_matrix(a, b, g), _rz(a) @ _ry(b) @ _rx(g), atol=1e-14)


def test_rotation_maps_platform_coordinates_to_base_coordinates():
    """docs/SPEC.md section 3: R maps {P} to {B}; a yaw of +90° turns X_P into Y_B, a pitch of +90° turns X_P into −Z_B."""
    np.testing.assert_allclose(rotation_matrix(math.pi / 2, 0, 0) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rotation_matrix(0, math.pi / 2, 0) @ [1, 0, 0], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(rotation_matrix(0, 0, math.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)


def test_batched_rotations_equal_single():
    """Property: rotation_matrices((N, 3)) equals rotation_matrix row by row."""
    rng = np.random.default_rng(3)
    angles = rng.uniform(-0.5, 0.5, size=(50, 3))
    Rb = rotation_matrices(angles)
    assert Rb.shape == (50, 3, 3)
    for k in range(50):
        np.testing.assert_array_equal(Rb[k], rotation_matrix(*angles[k]))


# ----------------------------------------------------------------------------- inverse kinematics (5)-(7)

def test_paper_length_at_z65_is_the_retracted_length():
    """Paper, Experiment 1 and docs/SPEC.md section 2 note: l_i = 74.68 cm at [0 0 65 0 0 0] (exactly 74.6751 cm)."""
    lengths = inverse_kinematics(GEOM, np.array([0, 0, 65.0, 0, 0, 0]))
    np.testing.assert_allclose(lengths, 74.6751, atol=5e-5)
    np.testing.assert_allclose(lengths, 74.68, atol=0.005)  # the paper's rounding


def test_paper_length_at_z95():
    """Paper, Experiment 1: l_i = 101.86 cm at [0 0 95 0 0 0] (101.8645 cm unrounded)."""
    lengths = inverse_kinematics(GEOM, np.array([0, 0, 95.0, 0, 0, 0]))
    np.testing.assert_allclose(lengths, 101.86, atol=0.005)
    np.testing.assert_allclose(lengths, 101.8645, atol=5e-5)


@given(st.floats(1.0, 200.0))
@settings(max_examples=50, deadline=None)
def test_zero_rotation_lengths_closed_form(z):
    """Closed form: with zero rotation and x = y = 0, l_i² = z² + |P_i − B_i|², the same for every link."""
    d2 = float(np.sum((GEOM.P[0] - GEOM.B[0]) ** 2))
    np.testing.assert_allclose(inverse_kinematics(GEOM, np.array([0, 0, z, 0, 0, 0])), math.sqrt(z * z + d2),
                               rtol=1e-14)


def test_link_vectors_join_base_joint_to_platform_joint():
    """docs/SPEC.md section 4: B_iP_i = p + R·P_i − B_i (checked against R built from elementary rotations)."""
    q = np.array([3.0, -2.0, 85.0, 0.1, -0.05, 0.07])
    R = _rz(q[3]) @ _ry(q[4]) @ _rx(q[5])
    expected = np.array([q[:3] + R @ GEOM.P[i] - GEOM.B[i] for i in range(6)])
    np.testing.assert_allclose(link_vectors(GEOM, q), expected, atol=1e-12)


@given(st.lists(workspace_poses, min_size=1, max_size=8))
@settings(PROPERTY, max_examples=60)
def test_batched_inverse_kinematics_equals_single(poses):
    """Property: inverse_kinematics_batch((N, 6)) equals inverse_kinematics row by row."""
    q = np.array(poses)
    batch = inverse_kinematics_batch(GEOM, q)
    single = np.array([inverse_kinematics(GEOM, p) for p in q])
    assert batch.shape == (len(poses), 6)
    np.testing.assert_allclose(batch, single, rtol=1e-14, atol=0)
    np.testing.assert_allclose(link_vectors_batch(GEOM, q), np.array([link_vectors(GEOM, p) for p in q]),
                               rtol=0, atol=1e-12)


def test_inverse_kinematics_accepts_lists():
    """Property: a pose given as a plain list is the same pose."""
    q = [1.0, 2.0, 80.0, 0.01, 0.02, 0.03]
    np.testing.assert_array_equal(inverse_kinematics(GEOM, q), inverse_kinematics(GEOM, np.array(q)))


# ----------------------------------------------------------------------------- length range

def test_length_check_accepts_the_paper_start_and_end_poses():
    """docs/SPEC.md section 2 note / paper Experiment 1: [0 0 65 0 0 0] (74.6751 cm) and z = 95 pass the range check."""
    check_lengths(inverse_kinematics(GEOM, np.array([0, 0, 65.0, 0, 0, 0])), CFG.links)
    check_lengths(inverse_kinematics(GEOM, np.array([0, 0, 95.0, 0, 0, 0])), CFG.links)
    check_lengths(np.full(6, 124.68), CFG.links)


@pytest.mark.parametrize("link", range(6))
@pytest.mark.parametrize("value", [74.6, 124.7, 10.0, 300.0])
def test_length_out_of_range_names_the_link(link, value):
    """Paper Table 1 range 74.68 <= l_i <= 124.68 cm: a length outside it raises LinkLengthError naming link i."""
    lengths = np.full(6, 90.0)
    lengths[link] = value
    with pytest.raises(LinkLengthError, match=rf"link {link + 1} length .* cm"):
        check_lengths(lengths, CFG.links)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_length_is_refused_by_the_range_check(value):
    """Bad input: a NaN/inf length raises NonFiniteInput naming the link."""
    lengths = np.full(6, 90.0)
    lengths[4] = value
    with pytest.raises(NonFiniteInput, match="link 5"):
        check_lengths(lengths, CFG.links)


# ----------------------------------------------------------------------------- bad poses

@pytest.mark.parametrize("field", range(6))
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_pose_names_the_field(field, value):
    """Bad input: a NaN/inf pose component raises NonFiniteInput naming the field (x..gamma)."""
    q = np.array([0, 0, 80.0, 0, 0, 0])
    q[field] = value
    for fn in (inverse_kinematics, link_vectors):
        with pytest.raises(NonFiniteInput, match=rf"\b{FIELDS[field]}\b"):
            fn(GEOM, q)


def test_non_finite_pose_in_a_batch_names_the_pose_and_field():
    """Bad input: in a batch, NonFiniteInput names the pose index and the field."""
    q = np.tile([0, 0, 80.0, 0, 0, 0], (5, 1))
    q[3, 4] = math.nan
    with pytest.raises(NonFiniteInput, match=r"pose 3.*beta"):
        inverse_kinematics_batch(GEOM, q)


def test_pose_of_the_wrong_size_is_refused():
    """Bad input: a pose with 5 components raises WorkspaceError (a ControlCoreError)."""
    with pytest.raises(WorkspaceError, match="6 components"):
        inverse_kinematics(GEOM, np.zeros(5))


# ----------------------------------------------------------------------------- half forward kinematics (9)-(16)

@given(workspace_poses)
@settings(PROPERTY)
def test_half_fk_with_true_orientation_returns_true_position(q):
    """Property (paper eq. (9)-(16)): half-FK(IK(q), R(q)) = position of q."""
    R = rotation_matrix(q[3], q[4], q[5])
    pos = HALF.position(inverse_kinematics(GEOM, q), R)
    assert pos.shape == (3,)
    np.testing.assert_allclose(pos, q[:3], atol=1e-9)


def test_half_fk_paper_experiment1_endpoints():
    """Paper, Experiment 1: lengths 74.6751 and 101.8645 cm with zero rotation give z = 65 and 95 cm."""
    for z in (65.0, 95.0):
        lengths = inverse_kinematics(GEOM, np.array([0, 0, z, 0, 0, 0]))
        np.testing.assert_allclose(HALF.position(lengths, np.eye(3)), [0, 0, z], atol=1e-10)


def test_half_fk_pseudo_inverse_rows_are_the_last_two_of_pinv_m():
    """Paper eq. (13)-(15): x, y are b̃_3, b̃_4 of (MᵀM)⁻¹Mᵀb; M (5×4) is constant."""
    M = HALF.M
    assert M.shape == (5, 4)
    np.testing.assert_allclose(HALF.rows_xy, (np.linalg.inv(M.T @ M) @ M.T)[2:4], atol=1e-12)


def test_half_fk_inconsistent_lengths_raise_workspace_error():
    """Bad input: lengths that no position can produce with the given orientation (z² < 0) raise WorkspaceError."""
    with pytest.raises(WorkspaceError, match="inconsistent"):
        HALF.position(np.full(6, 20.0), np.eye(3))


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_half_fk_non_finite_length_is_refused(value):
    """Bad input: a NaN/inf length never yields a position; NonFiniteInput names the link."""
    lengths = np.full(6, 90.0)
    lengths[2] = value
    with pytest.raises(NonFiniteInput, match="link 3"):
        HALF.position(lengths, np.eye(3))


def test_half_fk_non_finite_orientation_is_refused():
    """Bad input: a NaN in R never yields a position (NonFiniteInput)."""
    R = np.eye(3)
    R[0, 1] = math.nan
    with pytest.raises(NonFiniteInput):
        HALF.position(np.full(6, 90.0), R)


# ----------------------------------------------------------------------------- Jacobian

@given(workspace_poses)
@settings(PROPERTY, max_examples=80)
def test_length_jacobian_matches_finite_differences(q):
    """Property: the analytic ∂l/∂q (docs/SPEC.md section 6) equals central finite differences of eq. (7)."""
    J = length_jacobian(GEOM, q)
    assert J.shape == (6, 6)
    fd = np.empty((6, 6))
    for k in range(6):
        h = 1e-5 if k < 3 else 1e-7
        dq = np.zeros(6)
        dq[k] = h
        fd[:, k] = (inverse_kinematics(GEOM, q + dq) - inverse_kinematics(GEOM, q - dq)) / (2 * h)
    np.testing.assert_allclose(J, fd, rtol=0, atol=1e-6 * np.abs(fd).max())


def test_length_jacobian_position_columns_are_the_link_unit_vectors():
    """docs/SPEC.md section 6: the position columns of ∂l/∂q are the unit vectors i_i (transpose of D's force rows)."""
    q = np.array([2.0, -1.0, 90.0, 0.05, 0.02, -0.03])
    v = link_vectors(GEOM, q)
    np.testing.assert_allclose(length_jacobian(GEOM, q)[:, :3], v / np.linalg.norm(v, axis=1)[:, None],
                               atol=1e-15)


# ----------------------------------------------------------------------------- full forward kinematics

@given(workspace_poses, st.tuples(*[st.floats(-1.0, 1.0)] * 6))
@settings(PROPERTY)
def test_fk_of_ik_is_identity_from_a_nearby_guess(q, offset):
    """Property: FK(IK(q)) = q, warm-started from a guess within ±1 cm and ±1° of q."""
    guess = q + np.array(offset) * np.array([1, 1, 1, math.radians(1)] + [math.radians(1)] * 2)
    res = forward_kinematics(GEOM, inverse_kinematics(GEOM, q), guess=guess)
    np.testing.assert_allclose(res.pose, q, rtol=0, atol=5e-8)
    assert res.residual < 1e-9
    assert 0 <= res.iterations <= 30


@given(workspace_poses)
@settings(PROPERTY)
def test_fk_of_ik_is_identity_from_the_default_guess(q):
    """Property: FK(IK(q)) = q from the default guess (the middle of the workspace)."""
    res = forward_kinematics(GEOM, inverse_kinematics(GEOM, q))
    np.testing.assert_allclose(res.pose, q, rtol=0, atol=5e-8)
    assert res.residual < 1e-9


def test_fk_paper_experiment1_start_pose():
    """Paper, Experiment 1: all lengths 74.6751 cm (the retracted length) are the pose [0 0 65 0 0 0]."""
    res = forward_kinematics(GEOM, inverse_kinematics(GEOM, np.array([0, 0, 65.0, 0, 0, 0])), links=CFG.links)
    np.testing.assert_allclose(res.pose, [0, 0, 65, 0, 0, 0], atol=1e-9)


def test_fk_from_the_exact_pose_takes_no_iteration():
    """Property: warm-started at the answer, Newton stops at once with a residual below tolerance."""
    q = np.array([1.0, -2.0, 88.0, 0.03, -0.02, 0.05])
    res = forward_kinematics(GEOM, inverse_kinematics(GEOM, q), guess=q)
    assert res.iterations == 0
    assert res.residual < 1e-9
    np.testing.assert_array_equal(res.pose, q)


def test_fk_does_not_modify_the_guess():
    """Property: the warm-start guess array is left as it was."""
    guess = DEFAULT_GUESS.copy()
    forward_kinematics(GEOM, inverse_kinematics(GEOM, np.array([1.0, 1.0, 90.0, 0.02, 0.01, 0.0])), guess=guess)
    np.testing.assert_array_equal(guess, DEFAULT_GUESS)
    np.testing.assert_array_equal(DEFAULT_GUESS, [0, 0, 80.0, 0, 0, 0])


def test_fk_newton_converges_quadratically():
    """Closed form (Newton's method): from 1 cm away the residual reaches 1e-9 cm in a handful of steps."""
    q = np.array([1.0, -2.0, 88.0, 0.03, -0.02, 0.05])
    res = forward_kinematics(GEOM, inverse_kinematics(GEOM, q), guess=q + 0.01 * np.array([100, 100, 100, 1, 1, 1]))
    assert res.iterations <= 5


def _pairwise_unreachable(lengths: np.ndarray) -> bool:
    """Closed form necessary condition: P_i lies on the sphere of radius l_i about B_i, so
    |P_iP_j| (fixed by the platform) must lie between the least and the greatest distance of two
    points on the spheres about B_i and B_j. True when some pair violates it (no pose exists)."""
    for i in range(6):
        for j in range(i + 1, 6):
            dB = float(np.linalg.norm(GEOM.B[i] - GEOM.B[j]))
            dP = float(np.linalg.norm(GEOM.P[i] - GEOM.P[j]))
            least = max(0.0, dB - lengths[i] - lengths[j], abs(lengths[i] - lengths[j]) - dB)
            if dP < least or dP > dB + lengths[i] + lengths[j]:
                return True
    return False


@pytest.mark.parametrize("lengths", [
    [75, 75, 75, 75, 75, 400],             # wildly inconsistent: link 6 far longer than links 1 and 5 allow
    [10, 10, 10, 10, 10, 10],              # shorter than the joint circles allow
    [75, 75, 300, 75, 75, 75],
])
def test_fk_provably_unreachable_length_sets_raise(lengths):
    """Bad input (closed form proof in the test): length sets no pose can produce raise
    ForwardKinematicsError (never a garbage pose)."""
    lengths = np.array(lengths, dtype=float)
    assert _pairwise_unreachable(lengths)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no floating-point warning leaks out of the solver
        with pytest.raises(ForwardKinematicsError, match="reachable"):
            forward_kinematics(GEOM, lengths)


@pytest.mark.parametrize("lengths", [[75, 124, 75, 124, 75, 124], [124, 75, 124, 75, 124, 75]])
def test_fk_alternating_length_sets_raise(lengths):
    """Bad input: alternating retracted/extended links. No pose was found from 300 random starts
    (x, y ±60 cm, z 20..130 cm, angles ±80°) when this test was written: FK raises
    ForwardKinematicsError instead of returning a pose whose lengths differ."""
    with pytest.raises(ForwardKinematicsError):
        forward_kinematics(GEOM, np.array(lengths, dtype=float))


def test_fk_half_retracted_half_extended_is_a_real_pose():
    """Property: [75, 75, 75, 124, 124, 124] looks unreachable but is not: a pose with yaw ≈ 33°
    and roll ≈ −32° has exactly these lengths. FK must return it (its IK reproduces the lengths),
    not raise, and not return a pose whose lengths differ."""
    lengths = np.array([75, 75, 75, 124, 124, 124], dtype=float)
    res = forward_kinematics(GEOM, lengths)
    np.testing.assert_allclose(inverse_kinematics(GEOM, res.pose), lengths, atol=1e-9)
    assert abs(math.degrees(res.pose[3]) - 33.0) < 1.0 and abs(math.degrees(res.pose[5]) + 31.8) < 1.0


def test_fk_non_convergence_within_max_iter_is_reported():
    """Bad input: too few iterations from a far guess raise ForwardKinematicsError with the residual."""
    q = np.array([5.0, -5.0, 100.0, 0.1, -0.1, 0.1])
    with pytest.raises(ForwardKinematicsError, match="did not converge in 1 iterations"):
        forward_kinematics(GEOM, inverse_kinematics(GEOM, q), max_iter=1)


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_fk_non_finite_lengths_are_refused(value):
    """Bad input: a NaN/inf length raises NonFiniteInput."""
    lengths = np.full(6, 90.0)
    lengths[1] = value
    with pytest.raises(NonFiniteInput):
        forward_kinematics(GEOM, lengths)


def test_fk_wrong_number_of_lengths_is_refused():
    """Bad input: five lengths are not a length set (a ControlCoreError)."""
    with pytest.raises(ControlCoreError):
        forward_kinematics(GEOM, np.full(5, 90.0))


def test_fk_with_range_check_names_the_link():
    """Bad input: with the link range given, a length outside it raises LinkLengthError naming the link."""
    lengths = inverse_kinematics(GEOM, np.array([0, 0, 90.0, 0, 0, 0]))
    lengths[5] = 130.0
    with pytest.raises(LinkLengthError, match="link 6"):
        forward_kinematics(GEOM, lengths, links=CFG.links)
