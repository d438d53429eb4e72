"""Static link forces, eq. (17)-(33) (docs/SPEC.md section 7): payloads, f_P = D⁻¹p and cond(D).

Sign convention: f_P_ix is the component, along i_i (from B_i to P_i), of the force the platform
exerts on link i; negative in compression. Forces in kgf, lengths in cm. The force matrix D, the
right-hand side p and cond(D) come from the kernel :mod:`control_core.model.geometry`
(:class:`StaticsModel` and :func:`force_system` are re-exported here).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import NonFiniteInput, PayloadError, SingularConfiguration
from .geometry import (Geometry, StaticsModel, check_pose, condition_number, condition_numbers, force_system,
                       force_systems, rotation_matrix, solve)

__all__ = [
    "COND_SOLVE_LIMIT", "PointMass", "Payload", "unbalanced_payload", "balanced_payload", "StaticsModel",
    "StaticResult", "force_system", "static_forces", "BatchStatics", "static_forces_batch",
    "equilibrium_residual",
]

#: Beyond this cond(D) the solve is refused: the result would be numerical garbage.
COND_SOLVE_LIMIT = 1e10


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
        """Parse the payload document of docs/API.md: {"masses": [{"weight_kgf", "position_cm"}]}."""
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
class StaticResult:
    """Static forces of one pose: f_p shape (6,) kgf, cond(D), D (6, 6), p (6,)."""

    f_p: np.ndarray
    cond: float
    D: np.ndarray
    p: np.ndarray


def static_forces(model: StaticsModel, q: np.ndarray) -> StaticResult:
    """Static link forces f_P = D⁻¹ p, eq. (31), and cond(D) for one pose q (cm, rad).

    Returns StaticResult with f_p shape (6,) kgf (negative in compression) and cond the 2-norm
    condition number of D. Raises SingularConfiguration when cond(D) exceeds COND_SOLVE_LIMIT
    (the cond is attached).
    """
    D, p = force_system(model, q)
    cond = condition_number(D)
    if not cond < COND_SOLVE_LIMIT:  # also NaN (a degenerate pose)
        raise SingularConfiguration(f"force matrix D is singular (cond(D) = {cond:.3g})", cond)
    return StaticResult(solve(D, p), cond, D, p)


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
    q = check_pose(np.atleast_2d(q))
    lengths, D, p, _ = force_systems(model, q)
    if np.any(lengths <= 0):
        raise NonFiniteInput("a link of zero length")
    cond = condition_numbers(D)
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
