"""Geometry, rotation, inverse and forward kinematics (SPEC.md sections 2-6).

Poses inside the core are arrays ``q = [x, y, z, alpha, beta, gamma]``: position of O_P in {B}
in cm, yaw-pitch-roll (intrinsic Z-Y-X) in radians. Lengths are cm.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .config import Config, GeometryConfig, LinksConfig
from .errors import ForwardKinematicsError, LinkLengthError, NonFiniteInput, WorkspaceError


def _lapack_gufuncs():
    """numpy's own LAPACK gufuncs for singular values and a square solve, called without the
    Python wrappers of np.linalg.svd / np.linalg.solve: for a 6×6 the wrappers cost more than
    the factorisation (about 3 of 4 µs for solve, 6 of 8 µs for svd). They are checked against
    the public functions here; if numpy's private module differs, the public ones are used.
    Unlike np.linalg.solve they return NaN (with a RuntimeWarning) instead of raising on a
    singular matrix: callers check cond(D) first, or the result's finiteness."""
    public = (lambda a: np.linalg.svd(a, compute_uv=False)), np.linalg.solve
    try:
        from numpy.linalg import _umath_linalg as lapack
        svd, solve1 = lapack.svd, lapack.solve1
        a = np.array([[3.0, 1.0, 0.5], [1.0, 2.0, 0.0], [0.2, 0.0, 1.0]])
        b = np.array([1.0, 2.0, 3.0])
        if (np.allclose(svd(a), public[0](a), rtol=1e-14, atol=0)
                and np.allclose(solve1(a, b), public[1](a, b), rtol=1e-14, atol=0)):
            return svd, solve1
    except (ImportError, AttributeError, TypeError, ValueError):
        pass
    return public


#: singular values of a matrix, descending; solve of a square system (see :func:`_lapack_gufuncs`).
_singular_values, _solve = _lapack_gufuncs()


@dataclass(frozen=True, eq=False)
class Geometry:
    """Joint positions of the platform, eq. (2)-(4).

    Attributes
    ----------
    B : shape (6, 3), cm, base joints B_i in {B} (z = 0).
    P : shape (6, 3), cm, platform joints P_i in {P} (z = 0).
    base_radius, platform_radius : cm.
    """

    B: np.ndarray
    P: np.ndarray
    base_radius: float
    platform_radius: float
    #: [P_i]× for each joint, shape (6, 3, 3): skew_P[i] @ t = P_i × t (precomputed for the Jacobian).
    skew_P: np.ndarray = field(init=False, repr=False)
    #: [P_ix, P_iy, P_iz, 1] rows, shape (6, 4): P1 @ [[Rᵀ], [p]] = R P_i + p in one product.
    _P1: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "skew_P", skew_matrices(self.P))
        P1 = np.hstack([self.P, np.ones((6, 1))])
        P1.setflags(write=False)
        object.__setattr__(self, "_P1", P1)

    @classmethod
    def from_config(cls, cfg: Config | GeometryConfig) -> "Geometry":
        g = cfg.geometry if isinstance(cfg, Config) else cfg
        big, small = joint_angles(g.theta_b_rad, g.theta_p_rad)
        B = np.stack([g.base_radius_cm * np.cos(big), g.base_radius_cm * np.sin(big), np.zeros(6)], axis=1)
        P = np.stack([g.platform_radius_cm * np.cos(small), g.platform_radius_cm * np.sin(small),
                      np.zeros(6)], axis=1)
        B.setflags(write=False)
        P.setflags(write=False)
        return cls(B=B, P=P, base_radius=g.base_radius_cm, platform_radius=g.platform_radius_cm)


def joint_angles(theta_b: float, theta_p: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles Λ_i (base) and λ_i (platform), eq. (2), radians, shapes (6,), (6,).

    Λ_i = iπ/3 − θ_B/2 and Λ_{i+1} = Λ_i + θ_B for i = 1, 3, 5 (likewise λ with θ_P).
    """
    big = np.empty(6)
    small = np.empty(6)
    for i in (1, 3, 5):
        big[i - 1] = i * math.pi / 3 - theta_b / 2
        big[i] = big[i - 1] + theta_b
        small[i - 1] = i * math.pi / 3 - theta_p / 2
        small[i] = small[i - 1] + theta_p
    return big, small


def skew_matrices(vectors: np.ndarray) -> np.ndarray:
    """Cross-product matrices [a]× of vectors shape (N, 3): shape (N, 3, 3), [a]× b = a × b."""
    a = np.asarray(vectors, dtype=float)
    S = np.zeros((a.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -a[:, 2], a[:, 1]
    S[:, 1, 0], S[:, 1, 2] = a[:, 2], -a[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -a[:, 1], a[:, 0]
    S.setflags(write=False)
    return S


def rotation_matrix(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """R = Rz(α)·Ry(β)·Rx(γ), eq. (1) as corrected in SPEC.md section 3. Angles in rad.

    Returns shape (3, 3); maps coordinates in {P} to coordinates in {B}.
    """
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return np.array([
        [ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg],
        [sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg],
        [-sb, cb * sg, cb * cg],
    ])


def _pose_matrix(x: float, y: float, z: float, alpha: float, beta: float, gamma: float) -> np.ndarray:
    """[[Rᵀ], [x y z]], shape (4, 3): Geometry._P1 @ it = R P_i + p for all joints in one product
    (rows of eq. (5) before subtracting B_i). R itself is ``[:3].T``."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return np.array([[ca * cb, sa * cb, -sb],
                     [ca * sb * sg - sa * cg, sa * sb * sg + ca * cg, cb * sg],
                     [ca * sb * cg + sa * sg, sa * sb * cg - ca * sg, cb * cg],
                     [x, y, z]])


def rotation_matrices(angles: np.ndarray) -> np.ndarray:
    """Batched :func:`rotation_matrix`: angles shape (N, 3) rad → shape (N, 3, 3)."""
    a, b, g = angles[:, 0], angles[:, 1], angles[:, 2]
    ca, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    R = np.empty((angles.shape[0], 3, 3))
    R[:, 0, 0] = ca * cb
    R[:, 0, 1] = ca * sb * sg - sa * cg
    R[:, 0, 2] = ca * sb * cg + sa * sg
    R[:, 1, 0] = sa * cb
    R[:, 1, 1] = sa * sb * sg + ca * cg
    R[:, 1, 2] = sa * sb * cg - ca * sg
    R[:, 2, 0] = -sb
    R[:, 2, 1] = cb * sg
    R[:, 2, 2] = cb * cg
    return R


def _check_pose(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape == (6,) and math.isfinite(sum(q.tolist())):
        return q  # the common case, cheaply (NaN and ±inf make the sum non-finite)
    if q.shape[-1] != 6:
        raise WorkspaceError(f"a pose has 6 components [x, y, z, alpha, beta, gamma], got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        bad = np.argwhere(~np.isfinite(q))[0]
        names = ["x", "y", "z", "alpha", "beta", "gamma"]
        where = f"pose {int(bad[0])}, " if q.ndim == 2 else ""
        raise NonFiniteInput(f"{where}field {names[int(bad[-1])]} is not finite ({q[tuple(bad)]})")
    return q


def link_vectors(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """B_iP_i in {B}, eq. (5): shape (6, 3), cm, for one pose q (cm, rad)."""
    return geom._P1 @ _pose_matrix(*_check_pose(q).tolist()) - geom.B


def inverse_kinematics(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """Link lengths l_i = ‖B_iP_i‖, eq. (7): shape (6,), cm, for one pose q (cm, rad)."""
    v = link_vectors(geom, q)
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def link_vectors_batch(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """Batched eq. (5): poses shape (N, 6) (cm, rad) → link vectors shape (N, 6, 3), cm."""
    q = _check_pose(np.atleast_2d(q))
    R = rotation_matrices(q[:, 3:])
    return q[:, None, :3] + np.einsum("nij,kj->nki", R, geom.P) - geom.B[None]


def inverse_kinematics_batch(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """Batched eq. (7): poses shape (N, 6) (cm, rad) → lengths shape (N, 6), cm."""
    v = link_vectors_batch(geom, q)
    return np.sqrt(np.einsum("nij,nij->ni", v, v))


def check_lengths(lengths: np.ndarray, links: LinksConfig) -> None:
    """Raise LinkLengthError naming the link (1-6) when a length leaves its range (± tolerance)."""
    lengths = np.asarray(lengths, dtype=float)
    if not np.all(np.isfinite(lengths)):
        i = int(np.argmax(~np.isfinite(lengths)))
        raise NonFiniteInput(f"link {i + 1} length is not finite ({lengths[i]})")
    lo = links.min_length_cm - links.length_tolerance_cm
    hi = links.max_length_cm + links.length_tolerance_cm
    for i, l in enumerate(lengths):
        if l < lo or l > hi:
            raise LinkLengthError(
                f"link {i + 1} length {l:.4f} cm is outside [{links.min_length_cm}, {links.max_length_cm}] cm")


class HalfForwardKinematics:
    """The paper's on-line "half" forward kinematics, eq. (9)-(16).

    Position of O_P from the six lengths and a known orientation. Subtracting (7) for link 1 from
    (7) for links 2-6 gives five equations M·w = b, linear in w = [(Rᵀp)_x, (Rᵀp)_y, x, y] with a
    constant 5×4 matrix M; x and y are the last two entries of pinv(M)·b (only those two rows of
    the pseudo-inverse are kept, and they are computed once here). z follows from eq. (16).
    """

    def __init__(self, geom: Geometry):
        self.geom = geom
        dP = geom.P[1:, :2] - geom.P[0, :2]
        dB = geom.B[1:, :2] - geom.B[0, :2]
        self.M = np.hstack([2 * dP, -2 * dB])  # (5, 4), constant
        self.rows_xy = np.linalg.pinv(self.M)[2:4]  # (2, 5), the two rows needed
        self._const = geom.platform_radius ** 2 + geom.base_radius ** 2
        # Everything below is linear in s_i = l_i² + 2 (R P_i)·B_i: b = s[1:] − s[0] (12) and
        # z² = (1/6) Σ s_i − x² − y² − R_P² − R_B² (16). Since P_iz = B_iz = 0, (R P_i)·B_i =
        # Σ_kj R_kj P_ij B_ik over the upper-left 2×2 block of R. So [x, y, (1/6)Σs] =
        # A·l² + H·vec(R[:2, :2]) with constant A (3, 6) and H (3, 4), computed once here.
        diff = np.hstack([-np.ones((5, 1)), np.eye(5)])              # b = diff @ s
        A = np.vstack([self.rows_xy @ diff, np.full((1, 6), 1.0 / 6.0)])
        G = np.einsum("ij,ik->ikj", geom.P[:, :2], geom.B[:, :2]).reshape(6, 4)  # G[i, 2k+j] = P_ij B_ik
        self._A = A
        self._H = 2.0 * A @ G

    def position(self, lengths: np.ndarray, R: np.ndarray) -> np.ndarray:
        """[x, y, z] in cm from lengths shape (6,) cm and rotation R shape (3, 3). Eq. (12)-(16).

        Raises WorkspaceError when the lengths are inconsistent with the orientation (z² < 0),
        NonFiniteInput (naming the link) when a length or R is NaN or infinite.
        """
        lengths = np.asarray(lengths, dtype=float)
        R = np.asarray(R, dtype=float)
        x, y, m = (self._A @ (lengths * lengths) + self._H @ R[:2, :2].ravel()).tolist()
        z2 = m - x * x - y * y - self._const
        if not (0.0 < z2 < math.inf):
            bad = ~np.isfinite(lengths)
            if np.any(bad):
                i = int(np.argmax(bad))
                raise NonFiniteInput(f"half forward kinematics: link {i + 1} length is not finite ({lengths[i]})")
            if not np.all(np.isfinite(R)):
                raise NonFiniteInput("half forward kinematics: the orientation R is not finite")
            raise WorkspaceError(f"half forward kinematics: lengths inconsistent with the orientation (z² = {z2:.4g} cm²)")
        return np.array([x, y, math.sqrt(z2)])


def _body_jacobian(geom: Geometry, n: np.ndarray, R: np.ndarray) -> np.ndarray:
    """∂l/∂[p, ω], shape (6, 6): row i = [n_iᵀ, (P_i × Rᵀn_i)ᵀ], with ω the body angular
    velocity [P, Q, R] of (35). A small rotation ω·dt of the platform moves R P_i by
    R (ω × P_i) dt, so dl_i = n_i·dp + (P_i × Rᵀ n_i)·ω dt."""
    J = np.empty((6, 6))
    J[:, :3] = n
    J[:, 3:] = np.einsum("kij,kj->ki", geom.skew_P, n @ R)
    return J


def length_jacobian(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """Analytic ∂l/∂q, shape (6, 6), l in cm, q in cm and rad (SPEC section 6).

    Row i = [n_iᵀ, (P_i × Rᵀ n_i)ᵀ·E(β, γ)] with n_i the link unit vector and E the matrix of
    (35) that maps [α̇, β̇, γ̇] to the body rates [P, Q, R].
    """
    x, y, z, alpha, beta, gamma = _check_pose(q).tolist()
    T = _pose_matrix(x, y, z, alpha, beta, gamma)
    v = geom._P1 @ T - geom.B
    n = v / np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
    J = _body_jacobian(geom, n, T[:3].T)
    sb, cb, sg, cg = math.sin(beta), math.cos(beta), math.sin(gamma), math.cos(gamma)
    E = np.array([[-sb, 0.0, 1.0], [cb * sg, cg, 0.0], [cb * cg, -sg, 0.0]])  # eq. (35)
    J[:, 3:] = J[:, 3:] @ E
    return J


@dataclass(frozen=True)
class FKResult:
    """Result of :func:`forward_kinematics`: pose (6,) cm/rad, iterations, residual (max |Δl|, cm)."""

    pose: np.ndarray
    iterations: int
    residual: float


DEFAULT_GUESS = np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])
DEFAULT_GUESS.setflags(write=False)


def forward_kinematics(geom: Geometry, lengths: np.ndarray, guess: np.ndarray | None = None,
                       tol: float = 1e-9, max_iter: int = 30,
                       links: LinksConfig | None = None) -> FKResult:
    """Full forward kinematics: the pose whose IK gives `lengths`, by Newton-Raphson on eq. (7).

    lengths : shape (6,), cm. guess : pose (6,) cm/rad to warm-start from (default: the middle
    of the workspace). Returns FKResult. Raises ForwardKinematicsError when Newton does not
    converge to `tol` cm within `max_iter` iterations (poses outside the reachable set), and
    LinkLengthError when `links` is given and a length is outside its range.

    Each step solves the analytic Jacobian J in [p, body rates] (:func:`_body_jacobian`) and maps
    the rotational part to Euler-angle increments by (36). It is the Newton step of ∂l/∂q: with
    ∂l/∂q = J·diag(I, E), Δq = diag(I, E⁻¹)·J⁻¹·err, and E⁻¹ is (36).
    """
    lengths = np.asarray(lengths, dtype=float)
    if lengths.shape != (6,) or not (math.isfinite(sum(lengths.tolist())) or np.all(np.isfinite(lengths))):
        raise NonFiniteInput(f"forward kinematics needs 6 finite link lengths, got {lengths!r}")
    if links is not None:
        check_lengths(lengths, links)
    g0 = DEFAULT_GUESS if guess is None else np.asarray(guess, dtype=float)
    if g0.shape != (6,) or not (math.isfinite(sum(g0.tolist())) or np.all(np.isfinite(g0))):
        raise NonFiniteInput(f"forward kinematics needs a finite guess [x, y, z, alpha, beta, gamma], got {g0!r}")
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return _newton(geom, lengths, g0.tolist(), tol, max_iter)


def _newton(geom: Geometry, lengths: np.ndarray, q0: list[float], tol: float, max_iter: int) -> FKResult:
    """The iterations of :func:`forward_kinematics` (floating-point warnings off: a singular
    Jacobian shows as a non-finite step and is reported)."""
    x, y, z, alpha, beta, gamma = q0
    P1 = geom._P1
    B = geom.B
    skew_P = geom.skew_P
    residual = math.inf
    half_pi = math.pi / 2
    for it in range(1, max_iter + 1):
        T = _pose_matrix(x, y, z, alpha, beta, gamma)
        v = P1 @ T - B                                   # B_iP_i, eq. (5)
        lq = np.sqrt(np.einsum("ij,ij->i", v, v))        # eq. (7)
        err = lq - lengths
        residual = max(map(abs, err.tolist()))
        if residual < tol:
            return FKResult(np.array([x, y, z, alpha, beta, gamma]), it - 1, residual)
        n = v / lq[:, None]
        J = np.empty((6, 6))
        J[:, :3] = n
        J[:, 3:] = np.einsum("kij,kj->ki", skew_P, n @ T[:3].T)   # _body_jacobian, inlined
        dx, dy, dz, wp, wq, wr = _solve(J, err).tolist()
        if not math.isfinite(dx + dy + dz + wp + wq + wr):
            raise ForwardKinematicsError("forward kinematics: singular Jacobian (singular configuration)")
        # Body rates → Euler-angle increments, eq. (36).
        cb, sb = math.cos(beta), math.sin(beta)
        cg, sg = math.cos(gamma), math.sin(gamma)
        s = wq * sg + wr * cg
        da, db, dg = s / cb, wq * cg - wr * sg, wp + sb / cb * s
        # Damp steps that would flip the platform or leave the plausible workspace.
        big = max(abs(dx) / 20.0, abs(dy) / 20.0, abs(dz) / 20.0, abs(da) / 0.5, abs(db) / 0.5, abs(dg) / 0.5)
        scale = 1.0 / big if big > 1.0 else 1.0
        x, y, z = x - scale * dx, y - scale * dy, z - scale * dz
        alpha, beta, gamma = alpha - scale * da, beta - scale * db, gamma - scale * dg
        if (not math.isfinite(x + y + z + alpha + beta + gamma)) or z <= 0 or abs(beta) >= half_pi:
            raise ForwardKinematicsError(
                f"forward kinematics diverged from lengths {np.round(lengths, 4).tolist()} cm (unreachable?)")
    raise ForwardKinematicsError(
        f"forward kinematics did not converge in {max_iter} iterations (residual {residual:.3g} cm) "
        f"for lengths {np.round(lengths, 4).tolist()} cm: outside the reachable set?")
