"""Geometry, rotation, inverse and forward kinematics (SPEC.md sections 2-6).

Poses inside the core are arrays ``q = [x, y, z, alpha, beta, gamma]``: position of O_P in {B}
in cm, yaw-pitch-roll (intrinsic Z-Y-X) in radians. Lengths are cm.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import Config, GeometryConfig, LinksConfig
from .errors import ForwardKinematicsError, LinkLengthError, NonFiniteInput, WorkspaceError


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
    q = _check_pose(q)
    R = rotation_matrix(q[3], q[4], q[5])
    return q[:3] + geom.P @ R.T - geom.B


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
        self._Bxy = geom.B[:, :2].copy()
        self._Pxy = geom.P[:, :2].copy()

    def position(self, lengths: np.ndarray, R: np.ndarray) -> np.ndarray:
        """[x, y, z] in cm from lengths shape (6,) cm and rotation R shape (3, 3). Eq. (12)-(16).

        Raises WorkspaceError when the lengths are inconsistent with the orientation (z² < 0).
        """
        l2 = lengths * lengths
        RP = self._Pxy @ R[:2, :2].T          # (6, 2): (R P_i)_x, (R P_i)_y
        c = np.einsum("ij,ij->i", RP, self._Bxy)  # (R P_i)·B_i
        b = l2[1:] - l2[0] + 2.0 * (c[1:] - c[0])
        x, y = self.rows_xy @ b
        z2 = l2.mean() + c.sum() / 3.0 - x * x - y * y - self._const
        if not z2 > 0.0:
            raise WorkspaceError(f"half forward kinematics: lengths inconsistent with the orientation (z² = {z2:.4g} cm²)")
        return np.array([x, y, math.sqrt(z2)])


def _rotation_derivatives(alpha: float, beta: float, gamma: float) -> tuple[np.ndarray, ...]:
    """∂R/∂α, ∂R/∂β, ∂R/∂γ of eq. (1), each shape (3, 3)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    d_alpha = np.array([
        [-sa * cb, -sa * sb * sg - ca * cg, -sa * sb * cg + ca * sg],
        [ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg],
        [0.0, 0.0, 0.0]])
    d_beta = np.array([
        [-ca * sb, ca * cb * sg, ca * cb * cg],
        [-sa * sb, sa * cb * sg, sa * cb * cg],
        [-cb, -sb * sg, -sb * cg]])
    d_gamma = np.array([
        [0.0, ca * sb * cg + sa * sg, -ca * sb * sg + sa * cg],
        [0.0, sa * sb * cg - ca * sg, -sa * sb * sg - ca * cg],
        [0.0, cb * cg, -cb * sg]])
    return d_alpha, d_beta, d_gamma


def length_jacobian(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """Analytic ∂l/∂q, shape (6, 6): row i = [n_iᵀ, n_i·(∂R/∂α)P_i, n_i·(∂R/∂β)P_i, n_i·(∂R/∂γ)P_i]."""
    R = rotation_matrix(q[3], q[4], q[5])
    v = q[:3] + geom.P @ R.T - geom.B
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    J = np.empty((6, 6))
    J[:, :3] = n
    for k, dR in enumerate(_rotation_derivatives(q[3], q[4], q[5])):
        J[:, 3 + k] = np.einsum("ij,ij->i", n, geom.P @ dR.T)
    return J


@dataclass(frozen=True)
class FKResult:
    """Result of :func:`forward_kinematics`: pose (6,) cm/rad, iterations, residual (max |Δl|, cm)."""

    pose: np.ndarray
    iterations: int
    residual: float


DEFAULT_GUESS = np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])


def forward_kinematics(geom: Geometry, lengths: np.ndarray, guess: np.ndarray | None = None,
                       tol: float = 1e-9, max_iter: int = 30,
                       links: LinksConfig | None = None) -> FKResult:
    """Full forward kinematics: the pose whose IK gives `lengths`, by Newton-Raphson on eq. (7).

    lengths : shape (6,), cm. guess : pose (6,) cm/rad to warm-start from (default: the middle
    of the workspace). Returns FKResult. Raises ForwardKinematicsError when Newton does not
    converge to `tol` cm within `max_iter` iterations (poses outside the reachable set), and
    LinkLengthError when `links` is given and a length is outside its range.
    """
    lengths = np.asarray(lengths, dtype=float)
    if lengths.shape != (6,) or not np.all(np.isfinite(lengths)):
        raise NonFiniteInput(f"forward kinematics needs 6 finite link lengths, got {lengths!r}")
    if links is not None:
        check_lengths(lengths, links)
    q = np.array(DEFAULT_GUESS if guess is None else guess, dtype=float)
    residual = math.inf
    for it in range(1, max_iter + 1):
        R = rotation_matrix(q[3], q[4], q[5])
        v = q[:3] + geom.P @ R.T - geom.B
        lq = np.sqrt(np.einsum("ij,ij->i", v, v))
        err = lq - lengths
        residual = float(np.max(np.abs(err)))
        if residual < tol:
            return FKResult(q, it - 1, residual)
        n = v / lq[:, None]
        J = np.empty((6, 6))
        J[:, :3] = n
        for k, dR in enumerate(_rotation_derivatives(q[3], q[4], q[5])):
            J[:, 3 + k] = np.einsum("ij,ij->i", n, geom.P @ dR.T)
        try:
            step = np.linalg.solve(J, err)
        except np.linalg.LinAlgError:
            raise ForwardKinematicsError("forward kinematics: singular Jacobian (singular configuration)") from None
        # Damp steps that would flip the platform or leave the plausible workspace.
        scale = 1.0
        big = max(np.max(np.abs(step[:3])) / 20.0, np.max(np.abs(step[3:])) / 0.5)
        if big > 1.0:
            scale = 1.0 / big
        q = q - scale * step
        if not np.all(np.isfinite(q)) or q[2] <= 0 or abs(q[4]) >= math.pi / 2:
            raise ForwardKinematicsError(
                f"forward kinematics diverged from lengths {np.round(lengths, 4).tolist()} cm (unreachable?)")
    raise ForwardKinematicsError(
        f"forward kinematics did not converge in {max_iter} iterations (residual {residual:.3g} cm) "
        f"for lengths {np.round(lengths, 4).tolist()} cm: outside the reachable set?")
