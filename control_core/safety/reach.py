"""The boundary of the reachable volume: the positions the platform can take at one orientation,
for a payload, as a star-shaped surface around a centre (docs/SPEC.md section 14c).

A position p (cm) is **admissible** at the orientation (alpha, beta, gamma) when the pose
(p, alpha, beta, gamma) passes the three rules of the workspace map (:mod:`.workspace`), with the
same batched kernel (:func:`geometry.force_systems`):

- every link length of eq. (7) within the stroke range [min_length − tol, max_length + tol];
- cond(D) of eq. (33) below the halt threshold ``cond_halt`` (and D solvable, no vertical link);
- every one of the twelve load margins p_s·a_1 + f_P_ix and p_s·a_2 − f_P_ix above zero, with the
  static forces f_P of eq. (31) for the payload.

The surface is a ray march from the centre c: for each unit direction d of a sphere grid (the
vertices of a subdivided icosahedron), the radius r(d) is the first exit from the admissible set
along c + r·d, bracketed by a march of :data:`MARCH_STEPS` equal steps up to ``max_radius_cm``
and narrowed by :data:`BISECTIONS` halvings. So every vertex c + r(d)·d is admissible and the
point ``bracket_cm`` further out along d is not (on the grid of the march, the segment from c to
the vertex is admissible too). A direction admissible all the way to ``max_radius_cm`` is
reported ``capped``: the search radius, not the workspace, ends it there. Where the admissible
set is not star-shaped from c, the surface is the first exit (the near side of a hole or a cut).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..config import Config
from ..model.geometry import VERTICAL_LINK_TOL, Geometry, StaticsModel, force_systems
from ..model.kinematics import length_range
from ..model.statics import Payload
from .workspace import cond_and_margin

__all__ = ["MARCH_STEPS", "BISECTIONS", "ReachShell", "admissible_poses", "ray_radii", "reach_shell",
           "sphere_grid"]

#: Equal steps of the march out along each direction, from the centre to the search radius.
MARCH_STEPS = 32
#: Halvings of the bracket [last admissible, first not] found by the march.
BISECTIONS = 10


def admissible_poses(cfg: Config, geom: Geometry, payload: Payload, poses: np.ndarray,
                     cond_halt: float) -> np.ndarray:
    """Whether each pose (n, 6) cm/rad is admissible (module docstring): stroke, cond(D) below
    `cond_halt`, every load margin positive. Returns (n,) bool."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 6)
    lengths, D, p, h = force_systems(StaticsModel.build(cfg, geom, payload), poses)
    lo, hi = length_range(cfg.links)
    ok = ((lengths >= lo) & (lengths <= hi)).all(axis=1)
    if ok.any():
        cond, margin = cond_and_margin(cfg, D[ok], p[ok], (h[ok] < VERTICAL_LINK_TOL).any(axis=1))
        ok[ok] = (cond < cond_halt) & (margin > 0.0)
    return ok


def sphere_grid(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (n, 3) and triangles (m, 3) of an icosahedron subdivided `subdivisions`
    times (n = 10·4^k + 2, m = 20·4^k), outward-facing (counter-clockwise seen from outside)."""
    t = (1.0 + 5.0 ** 0.5) / 2.0
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
             (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
             (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
             (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    v = [np.asarray(x, float) / np.linalg.norm(x) for x in verts]
    for _ in range(int(subdivisions)):
        midpoint: dict[tuple[int, int], int] = {}

        def mid(i: int, j: int) -> int:
            key = (min(i, j), max(i, j))
            if key not in midpoint:
                m = v[i] + v[j]
                v.append(m / np.linalg.norm(m))
                midpoint[key] = len(v) - 1
            return midpoint[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    return np.array(v), np.array(faces, dtype=np.int32)


def ray_radii(ok: Callable[[np.ndarray], np.ndarray], centre: np.ndarray, dirs: np.ndarray,
              max_radius: float) -> tuple[np.ndarray, np.ndarray, float]:
    """For each unit direction d of `dirs` (n, 3), the first exit radius from the set where
    ``ok(points (k, 3)) → (k,) bool`` is true along centre + r·d: a march of MARCH_STEPS equal
    steps out to `max_radius`, then BISECTIONS halvings of the bracket. Returns the radii (n,)
    (each point admissible), capped (n,) bool (admissible out to `max_radius`) and the final
    bracket width (the radius plus it is not admissible, unless capped). The centre must be
    admissible."""
    n = len(dirs)
    step = max_radius / MARCH_STEPS
    radii = step * np.arange(1, MARCH_STEPS + 1)
    march = ok((centre + radii[None, :, None] * dirs[:, None, :]).reshape(-1, 3)).reshape(n, MARCH_STEPS)
    blocked = ~march
    capped = ~blocked.any(axis=1)
    first_out = np.where(capped, MARCH_STEPS, blocked.argmax(axis=1))
    lo = first_out * step                     # admissible (the centre for first_out = 0)
    hi = lo + step                            # not admissible (unless capped)
    active = ~capped
    for _ in range(BISECTIONS):
        if not active.any():
            break
        mid = 0.5 * (lo[active] + hi[active])
        inside = ok(centre + mid[:, None] * dirs[active])
        lo[active] = np.where(inside, mid, lo[active])
        hi[active] = np.where(inside, hi[active], mid)
    return lo, capped, step / 2 ** BISECTIONS


@dataclass(frozen=True)
class ReachShell:
    """The boundary surface of the admissible positions around ``centre_cm`` at ``angles_rad``.

    vertices_cm (n, 3) = centre + radius·direction; faces (m, 3) vertex indices, outward;
    radius_cm (n,); capped (n,) bool: admissible out to the search radius; bracket_cm: the
    width of each radius' final bracket (the vertex admissible, that much further out not)."""

    centre_cm: np.ndarray
    angles_rad: np.ndarray
    directions: np.ndarray
    radius_cm: np.ndarray
    capped: np.ndarray
    vertices_cm: np.ndarray
    faces: np.ndarray
    bracket_cm: float


def reach_shell(cfg: Config, geom: Geometry, payload: Payload | None, centre_cm, angles_rad,
                cond_halt: float, max_radius_cm: float, subdivisions: int = 3) -> ReachShell:
    """The reachable volume's boundary around `centre_cm` (3,) at the orientation `angles_rad`
    (alpha, beta, gamma, rad), searched out to `max_radius_cm` (module docstring). ValueError when
    the centre itself is not admissible (there is no volume around it to bound) or an argument
    is out of range."""
    centre = np.asarray(centre_cm, dtype=float).reshape(3)
    angles = np.asarray(angles_rad, dtype=float).reshape(3)
    if not (np.isfinite(centre).all() and np.isfinite(angles).all()):
        raise ValueError(f"centre {centre.tolist()} cm and angles {angles.tolist()} rad must be finite")
    if not (np.isfinite(max_radius_cm) and max_radius_cm > 0):
        raise ValueError(f"max_radius_cm must be a positive number of cm, got {max_radius_cm!r}")
    if not 0 <= int(subdivisions) <= 5:
        raise ValueError(f"subdivisions must be in [0, 5], got {subdivisions!r}")
    payload = payload if payload is not None else Payload()

    def ok(points: np.ndarray) -> np.ndarray:
        poses = np.column_stack([points, np.broadcast_to(angles, (len(points), 3))])
        return admissible_poses(cfg, geom, payload, poses, cond_halt)

    if not ok(centre[None])[0]:
        raise ValueError(f"the centre {np.round(centre, 3).tolist()} cm is not admissible at "
                         f"{np.round(np.degrees(angles), 3).tolist()} deg (stroke, cond(D) < {cond_halt:g}, "
                         f"load margins > 0): no reachable volume around it")
    dirs, faces = sphere_grid(subdivisions)
    radius, capped, bracket = ray_radii(ok, centre, dirs, float(max_radius_cm))
    return ReachShell(centre_cm=centre, angles_rad=angles, directions=dirs, radius_cm=radius,
                      capped=capped, vertices_cm=centre + radius[:, None] * dirs, faces=faces,
                      bracket_cm=bracket)
