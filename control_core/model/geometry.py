"""The geometry and statics kernel: one implementation of each quantity every other module uses.

- the joints B_i, P_i of eq. (2)-(4) (:class:`Geometry`);
- the rotation R = Rz(α)·Ry(β)·Rx(γ) of eq. (1) (docs/SPEC.md section 3), for one pose
  (:func:`rotation_matrix`, :func:`pose_matrix`) and batched (:func:`rotation_matrices`);
- the Euler-angle rates and body rates of eq. (35)/(36) (:func:`body_rate_matrix`,
  :func:`euler_rates_from_body`);
- the link vectors B_iP_i of eq. (5), single and batched (:func:`link_vectors`,
  :func:`link_vectors_batch`);
- the force matrix D and right-hand side p of eq. (31)-(33) (docs/SPEC.md section 7), single
  (:func:`force_system`) and batched (:func:`force_systems`), over the constants of one
  platform and payload (:class:`StaticsModel`);
- cond(D), the 2-norm condition number, single (:func:`condition_number`) and batched
  (:func:`condition_numbers` by SVD, :func:`condition_numbers_fast` by the eigenvalues of DᵀD);
- the LAPACK shortcut: numpy's own gufuncs for singular values and a square solve called
  without the Python wrappers of ``np.linalg`` (:data:`singular_values`, :data:`solve`,
  :data:`LINALG_BACKEND` says which path is active).

Poses are arrays ``q = [x, y, z, alpha, beta, gamma]``: position of O_P in {B} in cm,
yaw-pitch-roll (intrinsic Z-Y-X) in radians. Lengths in cm, forces in kgf. Pure numpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..config import Config, GeometryConfig
from ..errors import NonFiniteInput, WorkspaceError
from .pose import POSE_FIELDS

__all__ = [
    "Geometry", "StaticsModel", "joint_angles", "skew_matrices",
    "rotation_matrix", "rotation_matrices", "rotation_quaternion", "pose_matrix", "POSE_FIELDS", "check_pose",
    "body_rate_matrix", "euler_rates_from_body", "platform_joints", "link_vectors", "link_vectors_batch", "link_lengths_batch",
    "force_system", "force_systems", "VERTICAL_LINK_TOL",
    "condition_number", "condition_numbers", "condition_numbers_fast", "COND_REFINE",
    "singular_values", "solve", "LINALG_BACKEND", "LAPACK_GUFUNCS", "PUBLIC_LINALG",
]



# --------------------------------------------------------------------------- LAPACK shortcut

#: Names of the two linear-algebra paths (the value of :data:`LINALG_BACKEND`).
LAPACK_GUFUNCS = "numpy.linalg._umath_linalg"
PUBLIC_LINALG = "numpy.linalg"


def _public_singular_values(a: np.ndarray) -> np.ndarray:
    return np.linalg.svd(a, compute_uv=False)


def _select_linalg():
    """numpy's own LAPACK gufuncs for singular values and a square solve, called without the
    Python wrappers of np.linalg.svd / np.linalg.solve: for a 6×6 the wrappers cost more than
    the factorisation. They are checked against the public functions here; if numpy's private
    module is missing or differs, the public functions are used (pyproject.toml bounds numpy
    below 3). Unlike np.linalg.solve the gufunc returns NaN (with a RuntimeWarning) instead of
    raising on a singular matrix: callers check cond(D) first, or the result's finiteness.

    Returns (singular values, solve, the name of the path).
    """
    try:
        from numpy.linalg import _umath_linalg as lapack
        svd, solve1 = lapack.svd, lapack.solve1
        a = np.array([[3.0, 1.0, 0.5], [1.0, 2.0, 0.0], [0.2, 0.0, 1.0]])
        b = np.array([1.0, 2.0, 3.0])
        if (np.allclose(svd(a), _public_singular_values(a), rtol=1e-14, atol=0)
                and np.allclose(solve1(a, b), np.linalg.solve(a, b), rtol=1e-14, atol=0)):
            return svd, solve1, LAPACK_GUFUNCS
    except (ImportError, AttributeError, TypeError, ValueError):
        pass
    return _public_singular_values, np.linalg.solve, PUBLIC_LINALG


#: singular_values(A): singular values of A (..., m, n), descending. solve(A, b): the solution
#: of A x = b for a square A (n, n), b (n,). LINALG_BACKEND: which path is active.
singular_values, solve, LINALG_BACKEND = _select_linalg()


# --------------------------------------------------------------------------- joints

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


def _joint_circle(radius: float, angles: np.ndarray) -> np.ndarray:
    pts = np.stack([radius * np.cos(angles), radius * np.sin(angles), np.zeros(6)], axis=1)
    pts.setflags(write=False)
    return pts


@dataclass(frozen=True, eq=False)
class Geometry:
    """Joint positions of the platform, eq. (2)-(4).

    Attributes
    ----------
    B : shape (6, 3), cm, base joints B_i in {B} (z = 0).
    P : shape (6, 3), cm, platform joints P_i in {P} (z = 0).
    base_radius, platform_radius : cm.
    skew_P : shape (6, 3, 3), [P_i]× for each joint: skew_P[i] @ t = P_i × t.
    P1 : shape (6, 4), rows [P_ix, P_iy, P_iz, 1]: P1 @ :func:`pose_matrix` = R P_i + p.
    """

    B: np.ndarray
    P: np.ndarray
    base_radius: float
    platform_radius: float
    skew_P: np.ndarray = field(init=False, repr=False)
    P1: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "skew_P", skew_matrices(self.P))
        P1 = np.hstack([self.P, np.ones((6, 1))])
        P1.setflags(write=False)
        object.__setattr__(self, "P1", P1)

    @classmethod
    def from_config(cls, cfg: Config | GeometryConfig) -> "Geometry":
        g = cfg.geometry if isinstance(cfg, Config) else cfg
        big, small = joint_angles(g.theta_b_rad, g.theta_p_rad)
        return cls(B=_joint_circle(g.base_radius_cm, big), P=_joint_circle(g.platform_radius_cm, small),
                   base_radius=g.base_radius_cm, platform_radius=g.platform_radius_cm)


# --------------------------------------------------------------------------- rotation

def _rotation_entries(a, b, c, cos=math.cos, sin=math.sin) -> tuple:
    """The nine entries of R (eq. (1)) row by row, (r00, r01, r02, r10, ..., r22), for angles
    a = α, b = β, c = γ in rad: floats (with math.cos, math.sin) or arrays (with np.cos, np.sin).
    The one place where the rotation is written out."""
    ca, sa, cb, sb, cg, sg = cos(a), sin(a), cos(b), sin(b), cos(c), sin(c)
    return (ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg,
            sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg,
            -sb, cb * sg, cb * cg)


def rotation_matrix(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """R = Rz(α)·Ry(β)·Rx(γ), eq. (1) as corrected in docs/SPEC.md section 3. Angles in rad.

    Returns shape (3, 3); maps coordinates in {P} to coordinates in {B}.
    """
    return np.array(_rotation_entries(alpha, beta, gamma)).reshape(3, 3)


def _pose_rows(x: float, y: float, z: float, alpha: float, beta: float, gamma: float) -> tuple:
    """The 12 entries of [[Rᵀ], [x y z]] row by row (see :func:`pose_matrix`)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation_entries(alpha, beta, gamma)
    return (r00, r10, r20, r01, r11, r21, r02, r12, r22, x, y, z)


def pose_matrix(x: float, y: float, z: float, alpha: float, beta: float, gamma: float) -> np.ndarray:
    """[[Rᵀ], [x y z]], shape (4, 3), R of eq. (1): ``Geometry.P1 @ it`` = R P_i + p for all six
    joints in one product (eq. (5) before subtracting B_i). Angles in rad, position in cm."""
    return np.array(_pose_rows(x, y, z, alpha, beta, gamma)).reshape(4, 3)


def rotation_quaternion(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """The unit quaternion [w, x, y, z] of R (eq. (1)), w >= 0; angles in rad. Shape (4,).

    The product of the three axis quaternions qz(α)·qy(β)·qx(γ), written out.
    """
    ca, sa = math.cos(alpha / 2), math.sin(alpha / 2)
    cb, sb = math.cos(beta / 2), math.sin(beta / 2)
    cg, sg = math.cos(gamma / 2), math.sin(gamma / 2)
    q = np.array([
        ca * cb * cg + sa * sb * sg,
        ca * cb * sg - sa * sb * cg,
        ca * sb * cg + sa * cb * sg,
        sa * cb * cg - ca * sb * sg,
    ])
    return -q if q[0] < 0 else q


def rotation_matrices(angles: np.ndarray) -> np.ndarray:
    """Batched :func:`rotation_matrix`: angles shape (N, 3) rad → shape (N, 3, 3)."""
    angles = np.asarray(angles, dtype=float)
    entries = _rotation_entries(angles[:, 0], angles[:, 1], angles[:, 2], np.cos, np.sin)
    return np.stack(entries, axis=-1).reshape(angles.shape[0], 3, 3)


# --------------------------------------------------------------------------- angle rates

def body_rate_matrix(beta: float, gamma: float) -> np.ndarray:
    """E(β, γ) of eq. (35), shape (3, 3): body rates [P, Q, R] = E · [α̇, β̇, γ̇] (rad/s) for
    the Euler angles of eq. (1); angles in rad."""
    sb, cb, sg, cg = math.sin(beta), math.cos(beta), math.sin(gamma), math.cos(gamma)
    return np.array([[-sb, 0.0, 1.0], [cb * sg, cg, 0.0], [cb * cg, -sg, 0.0]])


def euler_rates_from_body(beta: float, gamma: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """(α̇, β̇, γ̇) from body rates (P, Q, R), eq. (36), the inverse of :func:`body_rate_matrix`:

        α̇ = (Q sin γ + R cos γ)/cos β,  β̇ = Q cos γ − R sin γ,  γ̇ = P + tan β (Q sin γ + R cos γ).

    Floats in rad and rad/s (any unit of rate: the map is linear in the rates)."""
    sg, cg = math.sin(gamma), math.cos(gamma)
    s = q * sg + r * cg
    return s / math.cos(beta), q * cg - r * sg, p + math.tan(beta) * s


# --------------------------------------------------------------------------- link vectors

def check_pose(q: np.ndarray) -> np.ndarray:
    """q as a float array, one pose (6,) or a batch (N, 6). Raises WorkspaceError for another
    shape and NonFiniteInput naming the pose (in a batch) and the field that is NaN or infinite."""
    q = np.asarray(q, dtype=float)
    if q.shape == (6,) and math.isfinite(sum(q.tolist())):
        return q  # the common case, cheaply (NaN and ±inf make the sum non-finite)
    if q.ndim == 0 or q.shape[-1] != 6:
        raise WorkspaceError(f"a pose has 6 components [x, y, z, alpha, beta, gamma], got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        bad = np.argwhere(~np.isfinite(q))[0]
        where = f"pose {int(bad[0])}, " if q.ndim == 2 else ""
        raise NonFiniteInput(f"{where}field {POSE_FIELDS[int(bad[-1])]} is not finite ({q[tuple(bad)]})")
    return q


def platform_joints(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """The platform joints in {B}, R P_i + p (eq. (5) before subtracting B_i): shape (6, 3), cm,
    for one pose q (6,) cm/rad. For drawing: the pose is not validated (a non-finite pose gives
    non-finite joints); :func:`link_vectors` validates it."""
    x, y, z, alpha, beta, gamma = np.asarray(q, dtype=float).tolist()
    return geom.P1 @ pose_matrix(x, y, z, alpha, beta, gamma)


def link_vectors(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """B_iP_i in {B}, eq. (5): shape (6, 3), cm, for one pose q (cm, rad)."""
    return geom.P1 @ pose_matrix(*check_pose(q).tolist()) - geom.B


def link_vectors_batch(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """Batched eq. (5): poses shape (N, 6) (cm, rad) → link vectors shape (N, 6, 3), cm."""
    q = check_pose(np.atleast_2d(q))
    R = rotation_matrices(q[:, 3:])
    return q[:, None, :3] + np.einsum("nij,kj->nki", R, geom.P) - geom.B[None]


def link_lengths_batch(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """Batched eq. (7): poses shape (N, 6) (cm, rad) → lengths ‖B_iP_i‖ shape (N, 6), cm."""
    v = link_vectors_batch(geom, q)
    return np.sqrt(np.einsum("nij,nij->ni", v, v))


# --------------------------------------------------------------------------- force system

@dataclass(frozen=True)
class StaticsModel:
    """Constants of the statics for one platform and payload, computed once.

    geom : the joints. total_weight : w_P in (30), platform plus payload, kgf. com : the
    combined centre of mass in {P}, shape (3,), cm. link_weight : w_i, kgf. arms : P_i − com in
    {P}, shape (6, 3), cm.
    """

    geom: Geometry
    total_weight: float
    com: np.ndarray
    link_weight: float
    arms: np.ndarray = field(init=False)
    # [a_i]× with its rows in the order z, y, x (the order of D's rows 0-2) for the six links as
    # one block matrix, shape (18, 18): block[6 j + i, 3 i + m] = ([a_i]×)[2 − j, m], so that
    # block @ vec(t) = vec(D[:3]) for t_i stacked by link.
    _moment_block: np.ndarray = field(init=False, repr=False)
    # Σ_i a_i, (ax, ay, az), cm.
    _arm_sum: tuple = field(init=False, repr=False)
    # Rows [−P_i, −1, B_i], shape (6, 7): times [[Rᵀ], [p], [I]] gives −(R P_i + p − B_i).
    _joints_minus_base: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        arms = self.geom.P - self.com
        object.__setattr__(self, "arms", arms)
        rows = skew_matrices(arms)[:, ::-1, :]
        block = np.zeros((18, 18))
        for i in range(6):
            for j in range(3):
                block[6 * j + i, 3 * i:3 * i + 3] = rows[i, j]
        block.setflags(write=False)
        object.__setattr__(self, "_moment_block", block)
        object.__setattr__(self, "_arm_sum", tuple(arms.sum(axis=0).tolist()))
        joints = np.hstack([-self.geom.P, -np.ones((6, 1)), self.geom.B])
        joints.setflags(write=False)
        object.__setattr__(self, "_joints_minus_base", joints)

    @classmethod
    def build(cls, cfg: Config, geom: Geometry, payload) -> "StaticsModel":
        """The model of the platform of `cfg` carrying `payload` (a statics.Payload)."""
        total, com = payload.centre_of_mass(cfg.weights.platform_kgf)
        return cls(geom=geom, total_weight=total, com=com, link_weight=cfg.weights.link_kgf)


_ONES_3x1 = np.ones((3, 1))

#: A link axis whose horizontal part ‖(i_ix, i_iy)‖ is below this is vertical: its frame (18)
#: is undefined (the transverse force is still well defined, and zero).
VERTICAL_LINK_TOL = 1e-12


def force_system(model: StaticsModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """D and p of eq. (31)-(33) for one pose q (cm, rad): shapes (6, 6), (6,) kgf.

    Column i of D: [−(a_i × t_i)_z, −(a_i × t_i)_y, −(a_i × t_i)_x, −i_ix, −i_iy, −i_iz] with a_i
    the arm from the combined centre of mass to P_i in {P} and t_i = Rᵀ i_i the link axis in {P}.
    p: the moments (same order) and the sum of the transverse link forces f_P_iz k_i, plus the
    total weight in p[5].

    The transverse link force is f_P_iz k_i = ½ w_i k_iz k_i = ½ w (k_B − i_iz i_i), eq. (26),
    (27) (k_i is the unit vector of k_B's part normal to i_i, k_iz its length). Its sums are
    linear in the columns of D: with A = Σ a_i and r = Rᵀ k_B,
        p[:3] = ½ w (D[:3] i_z + [A×r]_(z,y,x)),   p[3:] = ½ w (D[3:] i_z + 6 k_B) + W k_B,
    i.e. p = ½ w D i_z + c, computed with as few numpy calls as possible (it runs every cycle).
    """
    x, y, z, alpha, beta, gamma = check_pose(q).tolist()
    r00, r01, r02, r10, r11, r12, rx, ry, rz = _rotation_entries(alpha, beta, gamma)   # (rx, ry, rz) = Rᵀ k_B
    # [[Rᵀ], [p], [I]]: model._joints_minus_base @ it = B_i − P_i^B = −(link vector), eq. (5).
    T = np.array((r00, r10, rx, r01, r11, ry, r02, r12, rz, x, y, z,
                  1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)).reshape(7, 3)
    v = model._joints_minus_base @ T                             # −B_iP_i in {B}
    minus_i = v / np.sqrt((v * v) @ _ONES_3x1)                   # −i_i, (6, 3)
    # The moment rows of all six links in one (18, 18) block product, laid out as D[:3].
    top = (model._moment_block @ (minus_i @ T[:3].T).reshape(18)).reshape(3, 6)
    D = np.concatenate((top, minus_i.T))
    half_w = 0.5 * model.link_weight
    p = D @ (D[5] * -half_w)                                     # D[5] = −i_z
    ax, ay, az = model._arm_sum
    p[0] += half_w * (ax * ry - ay * rx)
    p[1] += half_w * (az * rx - ax * rz)
    p[2] += half_w * (ay * rz - az * ry)
    p[5] += 6.0 * half_w + model.total_weight
    return D, p


def force_systems(model: StaticsModel, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Batched :func:`force_system` with the link lengths, for poses (n, 6) cm/rad.

    Every vector component is held as its own (6 links, n poses) array instead of small
    trailing axes, which keeps the off-line check fast. The transverse link force is written
    ½ w (k_B − i_iz i_i), eq. (26)-(27), which needs no division by ‖i_i × k_B‖, so a vertical
    link is no special case for D and p.

    Returns lengths (n, 6) cm (eq. (7)), D (n, 6, 6), p (n, 6) kgf and the horizontal fraction
    h = ‖(i_ix, i_iy)‖ of each link axis (n, 6): below :data:`VERTICAL_LINK_TOL` the link is
    vertical and its frame (18) undefined.
    """
    x, y, z, a, b, c = np.asarray(poses, dtype=float).T
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation_entries(a, b, c, np.cos, np.sin)
    P, B = model.geom.P, model.geom.B
    px, py, pz = P[:, 0:1], P[:, 1:2], P[:, 2:3]
    vx = x + r00 * px + r01 * py + r02 * pz - B[:, 0:1]                        # B_iP_i, eq. (5)
    vy = y + r10 * px + r11 * py + r12 * pz - B[:, 1:2]
    vz = z + r20 * px + r21 * py + r22 * pz - B[:, 2:3]
    lengths = np.sqrt(vx * vx + vy * vy + vz * vz)                               # eq. (7)
    ix, iy, iz = vx / lengths, vy / lengths, vz / lengths                        # i_i
    h = np.sqrt(ix * ix + iy * iy)
    half_w = 0.5 * model.link_weight
    gx, gy, gz = -half_w * iz * ix, -half_w * iz * iy, half_w * (1.0 - iz * iz)  # f_P_iz k_i, (27)
    arms = model.arms
    ax, ay, az = arms[:, 0:1], arms[:, 1:2], arms[:, 2:3]
    tx = r00 * ix + r10 * iy + r20 * iz                                          # t_i = Rᵀ i_i
    ty = r01 * ix + r11 * iy + r21 * iz
    tz = r02 * ix + r12 * iy + r22 * iz
    n = x.shape[0]
    D = np.empty((6, 6, n))                                                      # eq. (33)
    D[0] = ay * tx - ax * ty
    D[1] = ax * tz - az * tx
    D[2] = az * ty - ay * tz
    D[3], D[4], D[5] = -ix, -iy, -iz
    ux = r00 * gx + r10 * gy + r20 * gz                                          # Rᵀ f_P_iz k_i
    uy = r01 * gx + r11 * gy + r21 * gz
    uz = r02 * gx + r12 * gy + r22 * gz
    p = np.empty((6, n))                                                         # eq. (32)
    p[0] = (ax * uy - ay * ux).sum(axis=0)
    p[1] = (az * ux - ax * uz).sum(axis=0)
    p[2] = (ay * uz - az * uy).sum(axis=0)
    p[3] = gx.sum(axis=0)
    p[4] = gy.sum(axis=0)
    p[5] = gz.sum(axis=0) + model.total_weight
    return lengths.T, np.ascontiguousarray(D.transpose(2, 0, 1)), np.ascontiguousarray(p.T), h.T


# --------------------------------------------------------------------------- cond(D)

#: cond(D) above this from the eigenvalue route is recomputed by SVD (see :func:`condition_numbers_fast`).
COND_REFINE = 1e4


def condition_number(D: np.ndarray) -> float:
    """cond(D) = σ_max / σ_min of one square matrix (the 2-norm condition number); inf when D
    is singular or its singular values are not finite."""
    s = singular_values(D).tolist()
    return s[0] / s[-1] if s[-1] > 0.0 else math.inf


def condition_numbers(D: np.ndarray) -> np.ndarray:
    """cond(D) by singular values for a batch of square matrices D (n, m, m) → (n,); inf
    where D is exactly singular."""
    s = singular_values(D)
    smin = s[..., -1]
    with np.errstate(divide="ignore"):
        return np.where(smin > 0, s[..., 0] / np.where(smin > 0, smin, 1.0), np.inf)


def condition_numbers_fast(D: np.ndarray) -> np.ndarray:
    """cond(D) for a batch D (n, 6, 6) → (n,), from a batched symmetric eigensolver.

    cond(D) = σ_max/σ_min = sqrt(λ_max(DᵀD) / λ_min(DᵀD)), about 2× faster than the SVD. Its
    relative rounding error grows like ε·cond², so where the result exceeds :data:`COND_REFINE`
    it is recomputed from the singular values (:func:`condition_numbers`, then as accurate as
    np.linalg.cond). An exactly singular D gives inf.
    """
    A = np.swapaxes(D, -1, -2) @ D
    w = np.linalg.eigvalsh(A)
    lo, hi = w[:, 0], w[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.sqrt(hi / np.where(lo > 0, lo, np.nan))
    refine = ~(c <= COND_REFINE)
    if refine.any():
        c[refine] = condition_numbers(D[refine])
    return c
