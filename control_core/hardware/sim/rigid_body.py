"""Rigid-body helpers of the simulated plant (docs/SPEC.md section 12): the kinematics of one pose
with its link-speed Jacobian (:class:`PoseFrame`), inverse and forward kinematics fused for the
plant's inner loop (:class:`PlantKinematics`), and the weights, inertias and Newton-Euler link
forces of platform, payload and links (:class:`MassModel`).

Units: cm, kgf, s, rad. Mass in kgf·s²/cm (a mass of m kg weighs m kgf; its mass is
m / g_c with g_c = 980.665 cm/s²). The twist [v_O; ω] is in {B}, cm/s and rad/s.
"""
from __future__ import annotations

import math

import numpy as np

from ...config import Config
from ...errors import ForwardKinematicsError, SingularConfiguration
from ...model.geometry import Geometry, rotation_matrix
from ...model.statics import Payload

__all__ = ["GRAVITY_CM_S2", "FK_TOL_CM", "FK_MAX_ITER", "cross_rows", "cross3", "skew", "PoseFrame",
           "PlantKinematics", "MassModel"]

#: Standard gravity, cm/s². A mass of m kg weighs m kgf and has mass m / GRAVITY_CM_S2 kgf·s²/cm.
GRAVITY_CM_S2 = 980.665

#: Forward kinematics inside the plant: convergence on the lengths, cm (10 nm; the pose is solved
#: afresh from the integrated ξ every step, so this never accumulates), and iteration cap.
FK_TOL_CM = 1e-6
FK_MAX_ITER = 25

def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross costs ~10x more at this size)."""
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    bx, by, bz = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=1)


_I3 = np.eye(3)
_I6 = np.eye(6)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for two 3-vectors (np.cross is slow at this size)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def skew(w: np.ndarray) -> np.ndarray:
    """[w]×, shape (3, 3): [w]× x = w × x."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


class PoseFrame:
    """Kinematic quantities of one pose, computed once and shared by FK, statics and dynamics.

    Attributes: q (6,) cm/rad; R (3, 3); r (6, 3) cm, R·P_i in {B}; n (6, 3) link unit vectors
    i_i; l (6,) cm; J (6, 6) link-speed Jacobian w.r.t. the twist [v_O; ω] in {B} (row i =
    [i_iᵀ, (r_i × i_i)ᵀ], so ξ̇ = J [v_O; ω] and Jᵀ f is the wrench of the axial forces about
    O_P); Jinv (6, 6); Jq_inv (6, 6), the inverse of ∂l/∂q (Euler angles), = blockdiag(I, T⁻¹) J⁻¹,
    computed when first asked for.
    """

    __slots__ = ("q", "R", "r", "n", "l", "J", "Jinv", "_jq_inv", "residual")

    def __init__(self, q, R, r, n, l):
        self.q, self.R, self.r, self.n, self.l = q, R, r, n, l
        J = np.empty((6, 6))
        J[:, :3] = n
        rx, ry, rz = r[:, 0], r[:, 1], r[:, 2]
        nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
        J[:, 3] = ry * nz - rz * ny                       # r_i × i_i, written in place
        J[:, 4] = rz * nx - rx * nz
        J[:, 5] = rx * ny - ry * nx
        self.J = J
        try:
            self.Jinv = np.linalg.inv(J)
        except np.linalg.LinAlgError:
            raise SingularConfiguration(
                f"simulated plant: singular link Jacobian at pose {np.round(q, 4).tolist()}") from None
        self._jq_inv = None
        self.residual = None     # l(q) − the lengths asked for, cm (6,), when solved by FK

    def euler_step(self, d: np.ndarray) -> np.ndarray:
        """Δq (6,) cm/rad to first order for link increments d (6,) cm: the twist J⁻¹d, its
        rotation turned into Euler-angle increments (ω = α̇ k_B + β̇ (−sin α, cos α, 0) + γ̇ R e_x)."""
        t = self.Jinv @ d
        wx, wy, wz = float(t[3]), float(t[4]), float(t[5])
        sa, ca = math.sin(self.q[3]), math.cos(self.q[3])
        cb = math.cos(self.q[4])
        g = (ca * wx + sa * wy) / cb
        return np.array([t[0], t[1], t[2], wz + math.sin(self.q[4]) * g, ca * wy - sa * wx, g])

    @property
    def Jq_inv(self) -> np.ndarray:
        """(∂l/∂q)⁻¹ (6, 6), q with Euler angles."""
        if self._jq_inv is None:
            q = self.q
            sa, ca = math.sin(q[3]), math.cos(q[3])
            tb, cb = math.tan(q[4]), math.cos(q[4])
            t_inv = np.array([[ca * tb, sa * tb, 1.0], [-sa, ca, 0.0], [ca / cb, sa / cb, 0.0]])
            jq = np.empty((6, 6))
            jq[:3] = self.Jinv[:3]
            jq[3:] = t_inv @ self.Jinv[3:]
            self._jq_inv = jq
        return self._jq_inv


class PlantKinematics:
    """Inverse and forward kinematics (5)-(7) fused for the plant's inner loop.

    Same mathematics as :mod:`control_core.model.kinematics` (the tests check that both agree), arranged
    so that one pose costs one evaluation and its Jacobian serves the statics, the twist and the
    next forward-kinematics solve.
    """

    def __init__(self, geom: Geometry):
        self.B = np.array(geom.B)
        self.P_T = np.ascontiguousarray(np.array(geom.P).T)

    def evaluate(self, q: np.ndarray):
        """R, r = R·P_i (6, 3), v = B_iP_i (6, 3) and l (6,) for pose q (cm, rad)."""
        R = rotation_matrix(q[3], q[4], q[5])
        r = (R @ self.P_T).T
        v = r + (q[:3] - self.B)
        l = np.sqrt(np.einsum("ij,ij->i", v, v))
        return R, r, v, l

    def frame(self, q: np.ndarray) -> PoseFrame:
        R, r, v, l = self.evaluate(q)
        return PoseFrame(q, R, r, v / l[:, None], l)

    def solve(self, lengths: np.ndarray, guess: np.ndarray, near: PoseFrame) -> PoseFrame:
        """The pose whose link lengths are `lengths` (cm), starting from `guess` (cm, rad).

        Chord iterations with the inverse Jacobian of `near` (the previous step's pose), which cut
        the error ~1000x per iteration for the moves of one control period; Newton iterations
        after three. Raises ForwardKinematicsError when it does not converge to FK_TOL_CM.
        """
        q = guess
        jq_inv = None
        for it in range(FK_MAX_ITER):
            R, r, v, l = self.evaluate(q)
            err = l - lengths
            if np.abs(err).max() < FK_TOL_CM:
                fr = PoseFrame(q, R, r, v / l[:, None], l)
                fr.residual = err
                return fr
            if it >= 3:
                jq_inv = PoseFrame(q, R, r, v / l[:, None], l).Jq_inv
            elif jq_inv is None:
                jq_inv = near.Jq_inv
            q = q - jq_inv @ err
            if not (q[2] > 0.0 and abs(q[4]) < math.pi / 2):   # also False for NaN
                break
        raise ForwardKinematicsError(
            f"simulated plant: forward kinematics failed for lengths {np.round(lengths, 4).tolist()} cm "
            "(outside the reachable set or through a singular configuration)")


class MassModel:
    """Weights and inertias of platform, payload and links (docs/SPEC.md section 12), kgf and kgf·s²/cm.

    The statics of the paper are the special case of zero velocity and acceleration.
    """

    def __init__(self, cfg: Config, payload: Payload):
        pc = cfg.plant
        self.payload = payload
        self.link_weight = cfg.weights.link_kgf
        self.link_mass = self.link_weight / GRAVITY_CM_S2
        self.total_weight, self.com = payload.centre_of_mass(cfg.weights.platform_kgf)
        self.mass = self.total_weight / GRAVITY_CM_S2
        m_p = cfg.weights.platform_kgf / GRAVITY_CM_S2
        rp2 = cfg.geometry.platform_radius_cm ** 2
        c = self.com
        inertia = np.diag([pc.platform_inertia_xy_factor, pc.platform_inertia_xy_factor,
                           pc.platform_inertia_z_factor]) * m_p * rp2
        inertia = inertia + m_p * (c @ c * np.eye(3) - np.outer(c, c))
        for m in payload.masses:
            s = np.asarray(m.position_cm) - c
            inertia = inertia + (m.weight_kgf / GRAVITY_CM_S2) * (s @ s * np.eye(3) - np.outer(s, s))
        self.inertia_p = inertia  # about the combined centre of mass, in {P}, kgf·cm·s²

    def static_forces(self, fr: PoseFrame) -> np.ndarray:
        """Static f_P_ix (6,) kgf at the pose of `fr`, eq. (31) solved as Jᵀ f = −(wrench of loads).

        Force balance and moment balance about O_P in {B} (docs/SPEC.md section 7: any moment point
        and frame give the same solution as D f = p).
        """
        wl = self.link_weight
        sr = fr.r.sum(axis=0)
        rho = fr.R @ self.com
        W = self.total_weight
        g6 = np.array([0.0, 0.0, 3.0 * wl + W,
                       0.5 * wl * sr[1] + W * rho[1], -0.5 * wl * sr[0] - W * rho[0], 0.0])
        return 0.5 * wl * fr.n[:, 2] - fr.Jinv.T @ g6

    def dynamics(self, fr: PoseFrame, twist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Link-space dynamics at the pose of `fr` moving with `twist` = [v_O; ω] ({B}, cm/s, rad/s).

        Returns (f_static (6,), f_base (6,), W (6, 6)) such that the dynamic axial link forces are
        f = f_base + W ξ̈ for link accelerations ξ̈ (cm/s²); kgf and kgf·s²/cm.

        Newton-Euler about O_P: Jᵀ f = −M₆ a + (static and centripetal/gyroscopic wrenches), with
        a = [a_O; ω̇] = J⁻¹(ξ̈ − ξ̈_v) and ξ̈_v the link accelerations at zero a (the moving
        geometry). M₆ sums the rigid platform + payload (mass m, inertia about the combined centre
        of mass) and the links: a link of mass m_l at mid-link rotating about B_i exerts on P_i the
        transverse force ½(w_l k_B + m_l a_Pi / 2)⊥ (moment balance about B_i; its midpoint moves
        with a_Pi / 2), i.e. an effective m_l/4 at P_i off the link axis (Σ_i S_iᵀ Π_i S_i with
        S_i = [I, −[r_i]×], Π_i = I − i_i i_iᵀ, = G₆ − JᵀJ). The axial inertia of the piston rods
        is neglected, as in the paper.
        """
        f_s = self.static_forces(fr)
        r, n, R = fr.r, fr.n, fr.R
        rho = R @ self.com
        ml4 = 0.25 * self.link_mass
        m = self.mass
        inertia_b = R @ self.inertia_p @ R.T
        sr = r.sum(axis=0)
        M6 = np.empty((6, 6))
        sk_r, sk_c = skew(sr), skew(rho)
        M6[:3, :3] = (6.0 * ml4 + m) * _I3
        M6[:3, 3:] = -(ml4 * sk_r + m * sk_c)
        M6[3:, :3] = ml4 * sk_r + m * sk_c
        M6[3:, 3:] = (ml4 * (np.einsum("ij,ij->", r, r) * _I3 - r.T @ r)
                      + m * (rho @ rho * _I3 - np.outer(rho, rho)) + inertia_b)
        Jinv = fr.Jinv
        # −J⁻ᵀ (M6 − (m_l/4) JᵀJ) J⁻¹ = (m_l/4) I − J⁻ᵀ M6 J⁻¹.
        W = ml4 * _I6 - Jinv.T @ M6 @ Jinv
        if not twist.any():
            return f_s, f_s.copy(), W
        v_o, w = twist[:3], twist[3:]
        ww = w @ w
        cent = (r @ w)[:, None] * w - r * ww                  # ω × (ω × r_i), (6, 3), cm/s²
        cent_c = (rho @ w) * w - rho * ww
        n_cent = np.einsum("ij,ij->i", n, cent)
        perp = cent - n_cent[:, None] * n                      # its part off the link axis
        b_v = np.empty(6)
        b_v[:3] = -ml4 * perp.sum(axis=0) - m * cent_c
        b_v[3:] = (-ml4 * cross_rows(r, perp).sum(axis=0) - m * cross3(rho, cent_c)
                   - cross3(w, inertia_b @ w))
        v_p = v_o - cross_rows(r, np.broadcast_to(w, (6, 3)))    # v_O + ω × r_i
        xi_dot_geo = np.einsum("ij,ij->i", n, v_p)
        xi_ddot_v = (np.einsum("ij,ij->i", v_p, v_p) - xi_dot_geo * xi_dot_geo) / fr.l + n_cent
        f_base = f_s + Jinv.T @ b_v - W @ xi_ddot_v
        return f_s, f_base, W
