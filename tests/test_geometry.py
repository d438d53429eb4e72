"""The geometry and statics kernel (control_core.model.geometry): rotation, link vectors, D and p,
cond(D) and the LAPACK shortcut, single-pose and batched forms against each other.

Sources: "SPEC" (docs/SPEC.md), "closed form" (derived in the test), "property" (hypothesis
over the workspace).
"""
from __future__ import annotations

import ast
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.workspace import PROPERTY, workspace_poses

from control_core.model import geometry as gm
from control_core.config import load_config
from control_core.errors import NonFiniteInput, WorkspaceError
from control_core.model.statics import unbalanced_payload

CFG = load_config()
GEOM = gm.Geometry.from_config(CFG)
MODEL = gm.StaticsModel.build(CFG, GEOM, unbalanced_payload(GEOM))
CORE = Path(gm.__file__).resolve().parent.parent   # control_core/


def _axis_rotations(a, b, c):
    ca, sa, cb, sb, cg, sg = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1.0]])
    ry = np.array([[cb, 0, sb], [0, 1.0, 0], [-sb, 0, cb]])
    rx = np.array([[1.0, 0, 0], [0, cg, -sg], [0, sg, cg]])
    return rz @ ry @ rx


# ----------------------------------------------------------------------------- the LAPACK shortcut

def test_the_lapack_gufunc_path_is_active_with_this_numpy():
    """The hot paths call numpy's LAPACK gufuncs directly with the numpy this console pins
    (pyproject.toml bounds it below 3); if a numpy release moves them, this test names the
    public fallback that took over (slower, same results)."""
    assert gm.LINALG_BACKEND == gm.LAPACK_GUFUNCS, f"fell back to {gm.LINALG_BACKEND}"
    from numpy.linalg import _umath_linalg
    assert gm.singular_values is _umath_linalg.svd and gm.solve is _umath_linalg.solve1


def test_fast_lapack_calls_equal_numpy_linalg():
    """Property: the wrapper-free singular values and solve used on the hot paths equal
    np.linalg.svd(compute_uv=False) and np.linalg.solve."""
    rng = np.random.default_rng(11)
    for _ in range(20):
        A = rng.normal(size=(6, 6))
        b = rng.normal(size=6)
        np.testing.assert_allclose(gm.singular_values(A), np.linalg.svd(A, compute_uv=False), rtol=1e-13)
        np.testing.assert_allclose(gm.solve(A, b), np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
    F = np.asfortranarray(rng.normal(size=(6, 6)))  # D is a transposed view on the statics path
    np.testing.assert_allclose(gm.singular_values(F), np.linalg.svd(F, compute_uv=False), rtol=1e-13)
    np.testing.assert_allclose(gm.solve(F, b), np.linalg.solve(F, b), rtol=1e-10, atol=1e-12)


def test_lapack_solve_of_a_singular_matrix_is_not_finite():
    """Property: the gufunc solve does not raise on a singular matrix (callers check cond(D)
    or finiteness first); its result is not finite, so it cannot pass for a solution."""
    A = np.ones((6, 6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        x = gm.solve(A, np.arange(6.0))
    assert not np.all(np.isfinite(x))


# ----------------------------------------------------------------------------- rotation

@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
@settings(max_examples=60, deadline=None)
def test_rotation_is_rz_ry_rx_in_every_form(a, b, c):
    """docs/SPEC.md section 3: R = Rz(α)·Ry(β)·Rx(γ); the single, the pose-matrix and the batched form
    are the same matrix."""
    R = _axis_rotations(a, b, c)
    np.testing.assert_allclose(gm.rotation_matrix(a, b, c), R, atol=1e-14)
    np.testing.assert_allclose(gm.pose_matrix(1.0, 2.0, 3.0, a, b, c)[:3].T, R, atol=1e-14)
    np.testing.assert_allclose(gm.pose_matrix(1.0, 2.0, 3.0, a, b, c)[3], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(gm.rotation_matrices(np.array([[a, b, c], [0, 0, 0]]))[0], R, atol=1e-14)


# ----------------------------------------------------------------------------- link vectors

@given(st.lists(workspace_poses, min_size=1, max_size=5))
@settings(PROPERTY, max_examples=40)
def test_link_vectors_single_and_batched_agree(poses):
    """Property: eq. (5) single and batched agree; lengths are their norms; the platform joints
    are the link vectors plus B_i."""
    q = np.array(poses)
    batch = gm.link_vectors_batch(GEOM, q)
    lengths = gm.link_lengths_batch(GEOM, q)
    for k, pose in enumerate(q):
        v = gm.link_vectors(GEOM, pose)
        np.testing.assert_allclose(batch[k], v, atol=1e-12)
        np.testing.assert_allclose(lengths[k], np.linalg.norm(v, axis=1), rtol=1e-14)
        np.testing.assert_allclose(gm.platform_joints(GEOM, pose), v + GEOM.B, atol=1e-12)
        R = _axis_rotations(*pose[3:])
        np.testing.assert_allclose(v, pose[:3] + GEOM.P @ R.T - GEOM.B, atol=1e-12)


@pytest.mark.parametrize("field,name", list(enumerate(gm.POSE_FIELDS)))
def test_check_pose_names_the_pose_and_the_field(field, name):
    """Bad input: a NaN pose component is named (pose index in a batch, field)."""
    q = np.zeros((3, 6))
    q[:, 2] = 80.0
    q[1, field] = math.nan
    with pytest.raises(NonFiniteInput, match=rf"pose 1, field {name}\b"):
        gm.check_pose(q)
    with pytest.raises(NonFiniteInput, match=rf"field {name}\b"):
        gm.link_vectors(GEOM, q[1])


def test_check_pose_refuses_a_wrong_shape():
    """Bad input: a pose of 5 components, or a scalar, is a WorkspaceError with the shape."""
    with pytest.raises(WorkspaceError, match=r"\(5,\)"):
        gm.check_pose(np.zeros(5))
    with pytest.raises(WorkspaceError, match=r"\(\)"):
        gm.check_pose(np.float64(1.0))


# ----------------------------------------------------------------------------- D, p and cond(D)

@given(st.lists(workspace_poses, min_size=1, max_size=5))
@settings(PROPERTY, max_examples=40)
def test_force_system_single_and_batched_agree(poses):
    """Property: D, p of eq. (31)-(33) from the single-pose and the batched form agree to
    rounding; cond(D) by one SVD, by batched SVD and by the eigenvalues of DᵀD agree."""
    q = np.array(poses)
    lengths, D, p, h = gm.force_systems(MODEL, q)
    fast = gm.condition_numbers_fast(D)
    svd = gm.condition_numbers(D)
    for k, pose in enumerate(q):
        D1, p1 = gm.force_system(MODEL, pose)
        np.testing.assert_allclose(D[k], D1, atol=1e-12)
        np.testing.assert_allclose(p[k], p1, rtol=1e-11, atol=1e-9)
        c = gm.condition_number(D1)
        assert c == pytest.approx(np.linalg.cond(D1), rel=1e-10)
        assert svd[k] == pytest.approx(c, rel=1e-10)
        assert fast[k] == pytest.approx(c, rel=1e-8)
        np.testing.assert_allclose(h[k], np.hypot(*(gm.link_vectors(GEOM, pose)[:, :2] / lengths[k][:, None]).T))


def test_condition_number_of_singular_and_non_finite_matrices_is_inf():
    """Closed form: a singular matrix has cond = inf in every form; so does a NaN matrix in the
    single form (never NaN, so a comparison with a threshold cannot pass by accident)."""
    S = np.ones((6, 6))
    S[0, 0] = 0.0
    Z = np.zeros((6, 6))
    assert gm.condition_number(Z) == math.inf
    assert gm.condition_numbers(Z[None])[0] == math.inf
    assert gm.condition_numbers_fast(Z[None])[0] == math.inf
    assert gm.condition_numbers_fast(S[None])[0] > 1e15
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert gm.condition_number(np.full((6, 6), np.nan)) == math.inf


# ----------------------------------------------------------------------------- one kernel

def test_the_rotation_is_written_out_once_in_the_core():
    """Structure: the trigonometric products of eq. (1) (``ca * cb``) appear in the kernel only;
    kinematics, statics, safety and the plant call it."""
    hits = []
    for path in sorted(CORE.rglob("*.py")):
        text = path.read_text()
        if "ca * cb" in text and path.name != "geometry.py":
            hits.append(path.name)
    assert hits == []


def test_no_private_name_is_imported_across_core_modules():
    """Structure: no control_core module imports a ``_private`` name from another."""
    bad = []
    for path in sorted(CORE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("control_core")):
                bad += [f"{path.name}: {a.name}" for a in node.names if a.name.startswith("_")]
    assert bad == []


CORE_PACKAGES = ("model", "hardware")
KERNEL_MODULES = sorted(".".join(p.relative_to(CORE).with_suffix("").parts) for d in CORE_PACKAGES
                        for p in (CORE / d).rglob("*.py") if p.name != "__init__.py") + ["safety.offline"]


@pytest.mark.parametrize("name", KERNEL_MODULES)
def test_public_modules_declare_what_they_export(name):
    """Structure: each of these modules has ``__all__`` and every name in it exists."""
    import importlib

    mod = importlib.import_module(f"control_core.{name}")
    assert isinstance(mod.__all__, list) and mod.__all__
    assert [n for n in mod.__all__ if not hasattr(mod, n)] == []


def test_rotation_quaternion_is_the_rotation_matrix():
    """Closed form: the quaternion of (α, β, γ) rotates like R of eq. (1); w >= 0."""
    rng = np.random.default_rng(3)
    for a, b, c in rng.uniform(-1.4, 1.4, size=(20, 3)):
        w, x, y, z = gm.rotation_quaternion(a, b, c)
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        assert w >= 0
        np.testing.assert_allclose(R, gm.rotation_matrix(a, b, c), atol=1e-14)


@given(st.floats(-1.4, 1.4), st.floats(-math.pi, math.pi), st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3))
@settings(max_examples=60, deadline=None)
def test_euler_rates_invert_the_body_rate_matrix(beta, gamma, rates):
    """Property: eq. (36) inverts eq. (35): E(β, γ)·(36)(P, Q, R) = (P, Q, R)."""
    angle_rates = gm.euler_rates_from_body(beta, gamma, *rates)
    np.testing.assert_allclose(gm.body_rate_matrix(beta, gamma) @ angle_rates, rates, atol=1e-9)


def test_body_rate_matrix_is_the_rotation_derivative():
    """Closed form: Rᵀ·dR/dt = [ω]× with ω = E(β, γ)·[α̇, β̇, γ̇] (body rates, docs/SPEC.md section 8),
    by central differences of eq. (1)."""
    q = np.array([0.3, -0.2, 0.4])
    qd = np.array([0.5, -0.7, 0.9])
    h = 1e-6
    dR = (gm.rotation_matrix(*(q + h * qd)) - gm.rotation_matrix(*(q - h * qd))) / (2 * h)
    W = gm.rotation_matrix(*q).T @ dR
    w = gm.body_rate_matrix(q[1], q[2]) @ qd
    np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], w, atol=1e-8)
