"""Static link forces, eq. (17)-(33), the force matrix D and cond(D) (SPEC.md section 7).

Sign convention: f_P_ix is the component, along i_i (from B_i to P_i), of the force the platform
exerts on link i; negative in compression. Forces in kgf, lengths in cm.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .config import Config
from .errors import NonFiniteInput, PayloadError, SingularConfiguration
from .kinematics import (Geometry, _check_pose, _singular_values, _solve, rotation_matrices, rotation_matrix,
                         skew_matrices)

#: Beyond this cond(D) the solve is refused: the result would be numerical garbage.
COND_SOLVE_LIMIT = 1e10

_ONES_3x1 = np.ones((3, 1))


@dataclass(frozen=True)
class PointMass:
    """A payload point mass: weight in kgf at a position in {P}, cm."""

    weight_kgf: float
    position_cm: tuple[float, float, float]


@dataclass(frozen=True)
class Payload:
    """Point masses on the platform (positions in {P}). Empty = the bare platform."""

    masses: tuple[PointMass, ...] = ()

    @classmethod
    def from_document(cls, doc: dict | None) -> "Payload":
        """Parse the payload document of API.md: {"masses": [{"weight_kgf", "position_cm"}]}."""
        if doc is None:
            return cls()
        if not isinstance(doc, dict) or "masses" not in doc:
            raise PayloadError('a payload document is {"masses": [{"weight_kgf": kgf, "position_cm": [x, y, z]}]}')
        masses = doc["masses"]
        if not isinstance(masses, list):
            raise PayloadError("payload: masses must be a list")
        out = []
        for k, m in enumerate(masses):
            if not isinstance(m, dict):
                raise PayloadError(f"payload mass {k}: must be an object with weight_kgf and position_cm")
            w = m.get("weight_kgf")
            pos = m.get("position_cm")
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w <= 0:
                raise PayloadError(f"payload mass {k}: weight_kgf must be a finite number > 0 kgf, got {w!r}")
            if (not isinstance(pos, (list, tuple)) or len(pos) != 3
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pos)):
                raise PayloadError(f"payload mass {k}: position_cm must be 3 finite numbers in cm, got {pos!r}")
            out.append(PointMass(float(w), (float(pos[0]), float(pos[1]), float(pos[2]))))
        return cls(tuple(out))

    def to_document(self) -> dict:
        return {"masses": [{"weight_kgf": m.weight_kgf, "position_cm": list(m.position_cm)} for m in self.masses]}

    @property
    def weight(self) -> float:
        """Total payload weight, kgf."""
        return float(sum(m.weight_kgf for m in self.masses))

    def centre_of_mass(self, platform_kgf: float) -> tuple[float, np.ndarray]:
        """(total weight of platform + payload in kgf, combined centre of mass in {P} in cm)."""
        total = platform_kgf + self.weight
        moment = np.zeros(3)
        for m in self.masses:
            moment += m.weight_kgf * np.asarray(m.position_cm)
        return total, moment / total


def unbalanced_payload(geom: Geometry) -> Payload:
    """The paper's unbalanced payload: 150 kgf point mass at P_1 (Fig. 6)."""
    return Payload((PointMass(150.0, tuple(float(v) for v in geom.P[0])),))


def balanced_payload(weight_kgf: float = 150.0) -> Payload:
    """The paper's calibration payload: a point mass at O_P."""
    return Payload((PointMass(weight_kgf, (0.0, 0.0, 0.0)),))


@dataclass(frozen=True)
class StaticsModel:
    """Constants of the statics for one platform and payload, computed once."""

    geom: Geometry
    total_weight: float          # w_P in (30): platform plus payload, kgf
    com: np.ndarray              # combined centre of mass in {P}, shape (3,), cm
    link_weight: float           # w_i, kgf
    arms: np.ndarray = field(init=False)  # P_i − com in {P}, shape (6, 3), cm
    # [a_i]× with its rows in the order z, y, x (the order of D's rows 0-2) for the six links as
    # one block matrix, shape (18, 18): block[6 j + i, 3 i + m] = ([a_i]×)[2 − j, m], so that
    # block @ vec(t) = vec(D[:3]) for t_i stacked by link.
    _moment_block: np.ndarray = field(init=False, repr=False)
    # Σ_i a_i, shape (3,), cm.
    _arm_sum: tuple = field(init=False, repr=False)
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
        # Rows [−P_i, −1, B_i], shape (6, 7): times [[Rᵀ], [p], [I]] gives −(R P_i + p − B_i).
        joints = np.hstack([-self.geom.P, -np.ones((6, 1)), self.geom.B])
        joints.setflags(write=False)
        object.__setattr__(self, "_joints_minus_base", joints)

    @classmethod
    def build(cls, cfg: Config, geom: Geometry, payload: Payload) -> "StaticsModel":
        total, com = payload.centre_of_mass(cfg.weights.platform_kgf)
        return cls(geom=geom, total_weight=total, com=com, link_weight=cfg.weights.link_kgf)


@dataclass(frozen=True)
class StaticResult:
    """Static forces of one pose: f_p shape (6,) kgf, cond(D), D (6, 6), p (6,)."""

    f_p: np.ndarray
    cond: float
    D: np.ndarray
    p: np.ndarray


def _cond_from_D(D: np.ndarray) -> np.ndarray:
    s = np.linalg.svd(D, compute_uv=False)
    smin = s[..., -1]
    with np.errstate(divide="ignore"):
        return np.where(smin > 0, s[..., 0] / np.where(smin > 0, smin, 1.0), np.inf)


def force_system(model: StaticsModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """D and p of eq. (31)-(33) for one pose q (cm, rad): shapes (6, 6), (6,).

    Column i of D: [−(a_i × t_i)_z, −(a_i × t_i)_y, −(a_i × t_i)_x, −i_ix, −i_iy, −i_iz] with a_i
    the arm from the combined centre of mass to P_i in {P} and t_i = Rᵀ i_i the link axis in {P}.
    p: the moments (same order) and the sum of the transverse link forces f_P_iz k_i, plus the
    total weight in p[5].
    """
    return _single_system(model, _check_pose(q))


def _single_system(model: StaticsModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """D, p for one validated pose, with as few numpy calls as possible (it runs every cycle).

    The transverse link force is f_P_iz k_i = ½ w_i k_iz k_i = ½ w (k_B − i_iz i_i), eq. (26),
    (27) (k_i is the unit vector of k_B's part normal to i_i, k_iz its length). Its sums are then
    linear in the columns of D: with A = Σ a_i and r = Rᵀ k_B,
        p[:3] = ½ w (D[:3] i_z + [A×r]_(z,y,x)),   p[3:] = ½ w (D[3:] i_z + 6 k_B) + W k_B,
    i.e. p = ½ w D i_z + c. The batched :func:`_system` computes the same D, p term by term.
    """
    x, y, z, alpha, beta, gamma = q.tolist()
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    rx, ry, rz = -sb, cb * sg, cb * cg                           # Rᵀ k_B (the last row of R)
    # [[Rᵀ], [p], [I]]: model._joints_minus_base @ it = B_i − P_i^B = −(link vector), eq. (5).
    T = np.array((ca * cb, sa * cb, rx,
                  ca * sb * sg - sa * cg, sa * sb * sg + ca * cg, ry,
                  ca * sb * cg + sa * sg, sa * sb * cg - ca * sg, rz,
                  x, y, z, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)).reshape(7, 3)
    v = model._joints_minus_base @ T                             # −B_iP_i in {B}
    minus_i = v / np.sqrt((v * v) @ _ONES_3x1)                   # −i_i, (6, 3)
    # Column i of D (33): [−(a_i × t_i)_(z,y,x), −i_i], t_i = Rᵀ i_i; the moment rows of all six
    # links in one (18, 18) block product, laid out as D[:3].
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


def _system(model: StaticsModel, R: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched D, p from rotations (N, 3, 3) and link vectors (N, 6, 3)."""
    lengths = np.sqrt(np.einsum("nij,nij->ni", v, v))
    ii = v / lengths[..., None]                                  # i_i in {B}
    # f_P_iz k_i = ½ w_i k_iz k_i (27) = ½ w_i (k_B − i_iz i_i): k_i = i_i × j_i with
    # j_i ∝ i_i × (−k_B) is the unit vector of k_B's part normal to i_i. Written this way it needs
    # no division by ‖i_i × k_B‖, so a vertical link (frame {J_i} undefined) is no special case.
    half_w = 0.5 * model.link_weight
    g = ii * (ii[..., 2:3] * -half_w)
    g[..., 2] += half_w
    # Link axes and transverse forces in {P}: t = Rᵀ x.
    t_i = np.einsum("nji,nkj->nki", R, ii)
    t_g = np.einsum("nji,nkj->nki", R, g)
    arms = model.arms[None]
    m_i = np.cross(arms, t_i)                                    # moment of a unit f_ix, in {P}
    m_g = np.cross(arms, t_g).sum(axis=1)
    N = v.shape[0]
    D = np.empty((N, 6, 6))
    D[:, 0, :] = -m_i[..., 2]
    D[:, 1, :] = -m_i[..., 1]
    D[:, 2, :] = -m_i[..., 0]
    D[:, 3:, :] = -np.swapaxes(ii, 1, 2)
    p = np.empty((N, 6))
    p[:, 0] = m_g[:, 2]
    p[:, 1] = m_g[:, 1]
    p[:, 2] = m_g[:, 0]
    p[:, 3:] = g.sum(axis=1)
    p[:, 5] += model.total_weight
    return D, p


def static_forces(model: StaticsModel, q: np.ndarray) -> StaticResult:
    """Static link forces f_P = D⁻¹ p, eq. (31), and cond(D) for one pose q (cm, rad).

    Returns StaticResult with f_p shape (6,) kgf (negative in compression) and cond the 2-norm
    condition number of D. Raises SingularConfiguration when cond(D) exceeds COND_SOLVE_LIMIT
    (the cond is attached).
    """
    D, p = _single_system(model, _check_pose(q))
    s = _singular_values(D).tolist()
    cond = s[0] / s[5] if s[5] > 0.0 else math.inf
    if not cond < COND_SOLVE_LIMIT:  # also NaN (a degenerate pose)
        raise SingularConfiguration(f"force matrix D is singular (cond(D) = {cond:.3g})", cond)
    return StaticResult(_solve(D, p), cond, D, p)


@dataclass(frozen=True)
class BatchStatics:
    """Static forces along N poses: f_p (N, 6) kgf (NaN where singular), cond (N,), lengths (N, 6) cm."""

    f_p: np.ndarray
    cond: np.ndarray
    lengths: np.ndarray


def static_forces_batch(model: StaticsModel, q: np.ndarray) -> BatchStatics:
    """Batched :func:`static_forces` for the off-line check: poses (N, 6) cm/rad.

    Singular poses are reported, not raised: their cond is inf and their forces NaN, so the
    caller can list them as violations with their time.
    """
    q = _check_pose(np.atleast_2d(q))
    R = rotation_matrices(q[:, 3:])
    v = q[:, None, :3] + np.einsum("nij,kj->nki", R, model.geom.P) - model.geom.B[None]
    lengths = np.sqrt(np.einsum("nij,nij->ni", v, v))
    if np.any(lengths <= 0):
        raise NonFiniteInput("a link of zero length")
    D, p = _system(model, R, v)
    cond = _cond_from_D(D)
    good = cond < COND_SOLVE_LIMIT
    f = np.full((q.shape[0], 6), np.nan)
    if np.any(good):
        f[good] = np.linalg.solve(D[good], p[good][..., None])[..., 0]
    return BatchStatics(f_p=f, cond=cond, lengths=lengths)


def equilibrium_residual(model: StaticsModel, q: np.ndarray, f_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Net force (3,) kgf and net moment about the centre of mass (3,) kgf·cm on the platform,
    computed independently of D in {B}: both are zero when f_p is the static solution."""
    R = rotation_matrix(q[3], q[4], q[5])
    v = q[:3] + model.geom.P @ R.T - model.geom.B
    ii = v / np.linalg.norm(v, axis=1, keepdims=True)
    jj = np.cross(ii, [0.0, 0.0, -1.0])
    jj /= np.linalg.norm(jj, axis=1, keepdims=True)
    kk = np.cross(ii, jj)
    f_links = f_p[:, None] * ii + (0.5 * kk[:, 2] * model.link_weight)[:, None] * kk  # on link i
    on_platform = -f_links
    weight = np.array([0.0, 0.0, -model.total_weight])
    force = on_platform.sum(axis=0) + weight
    com_b = q[:3] + R @ model.com
    arms_b = (q[:3] + model.geom.P @ R.T) - com_b
    moment = np.cross(arms_b, on_platform).sum(axis=0)
    return force, moment
