"""Inverse and forward kinematics (docs/SPEC.md sections 2-6).

Poses inside the core are arrays ``q = [x, y, z, alpha, beta, gamma]``: position of O_P in {B}
in cm, yaw-pitch-roll (intrinsic Z-Y-X) in radians. Lengths are cm. The joints, the rotation and
the link vectors come from the kernel :mod:`control_core.model.geometry` (re-exported here).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import LinksConfig
from ..errors import ForwardKinematicsError, LinkLengthError, NonFiniteInput, WorkspaceError
from .geometry import (Geometry, body_rate_matrix, check_pose, euler_rates_from_body, joint_angles, link_lengths_batch,
                       link_vectors, link_vectors_batch, pose_matrix, rotation_matrices, rotation_matrix, skew_matrices,
                       solve)

__all__ = [
    "Geometry", "joint_angles", "skew_matrices", "rotation_matrix", "rotation_matrices", "link_vectors",
    "link_vectors_batch", "inverse_kinematics", "inverse_kinematics_batch", "check_lengths", "length_range",
    "HalfForwardKinematics", "length_jacobian", "FKResult", "DEFAULT_GUESS", "forward_kinematics",
]


def inverse_kinematics(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """Link lengths l_i = ‖B_iP_i‖, eq. (7): shape (6,), cm, for one pose q (cm, rad)."""
    v = link_vectors(geom, q)
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def inverse_kinematics_batch(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """Batched eq. (7): poses shape (N, 6) (cm, rad) → lengths shape (N, 6), cm."""
    return link_lengths_batch(geom, q)


def length_range(links: LinksConfig, margin_cm: float = 0.0) -> tuple[float, float]:
    """The admissible link lengths [lo, hi], cm: [min_length_cm, max_length_cm] ± the range
    tolerance ``length_tolerance_cm``, widened by `margin_cm` (the on-line rule adds the sensor
    margin). The one definition of the range: :func:`check_lengths`, the off-line ``length`` rule
    (re-exported as ``control_core.safety.offline.length_range``), the loop's on-line range rule and the
    server's reachability checks all use it."""
    tol = links.length_tolerance_cm + margin_cm
    return links.min_length_cm - tol, links.max_length_cm + tol


def check_lengths(lengths: np.ndarray, links: LinksConfig) -> None:
    """Raise LinkLengthError naming the link (1-6) when a length leaves its range (± tolerance)."""
    lengths = np.asarray(lengths, dtype=float)
    if not np.all(np.isfinite(lengths)):
        i = int(np.argmax(~np.isfinite(lengths)))
        raise NonFiniteInput(f"link {i + 1} length is not finite ({lengths[i]})")
    lo, hi = length_range(links)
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
    """Analytic ∂l/∂q, shape (6, 6), l in cm, q in cm and rad (docs/SPEC.md section 6).

    Row i = [n_iᵀ, (P_i × Rᵀ n_i)ᵀ·E(β, γ)] with n_i the link unit vector and E the matrix of
    (35) that maps [α̇, β̇, γ̇] to the body rates [P, Q, R].
    """
    x, y, z, alpha, beta, gamma = check_pose(q).tolist()
    T = pose_matrix(x, y, z, alpha, beta, gamma)
    v = geom.P1 @ T - geom.B
    n = v / np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
    J = _body_jacobian(geom, n, T[:3].T)
    J[:, 3:] = J[:, 3:] @ body_rate_matrix(beta, gamma)   # eq. (35)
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
    P1 = geom.P1
    B = geom.B
    skew_P = geom.skew_P
    residual = math.inf
    half_pi = math.pi / 2
    for it in range(1, max_iter + 1):
        T = pose_matrix(x, y, z, alpha, beta, gamma)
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
        dx, dy, dz, wp, wq, wr = solve(J, err).tolist()
        if not math.isfinite(dx + dy + dz + wp + wq + wr):
            raise ForwardKinematicsError("forward kinematics: singular Jacobian (singular configuration)")
        da, db, dg = euler_rates_from_body(beta, gamma, wp, wq, wr)   # body rates → Euler increments, (36)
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
