"""The workspace map: cond(D), reachability and the smallest load margin over a grid of poses in
one plane through a pose (docs/SPEC.md section 14b, docs/API.md "Workspace map").

A plane varies two pose variables over fixed spans around the configured neutral pose, the other
four held at the pose ``at``:

- ``xy``, ``xz``, ``yz``: positions, x and y over ±:data:`XY_SPAN_STROKES` × the link stroke
  around the neutral x, y; z over ±:data:`Z_SPAN_STROKES` × the stroke around the neutral z;
- ``alpha-beta``: the angles alpha and beta over ±:data:`ANGLE_SPAN_DEG` degrees.

Each axis has ``resolution`` evenly spaced values, both ends included. At every pose, all at once
with the batched kernel of the off-line check (:func:`geometry.force_systems`,
cond(D) by :func:`geometry.condition_numbers_fast`):

- ``reachable``: all six link lengths of eq. (7) within [min_length − tol, max_length + tol],
  the range of the off-line ``length`` rule (:func:`kinematics.length_range`);
- ``cond``: cond(D) of eq. (33) at a reachable pose, infinite where D is singular or a link
  vertical; not computed (null) where the pose is not reachable;
- ``margin_min_kgf``: at a reachable pose, the smallest of the twelve load margins
  p_s·a_1 + f_P_ix and p_s·a_2 − f_P_ix (kgf, the radicands of (43)/(44)) with the static forces
  f_P of eq. (31) and the payload given; null where the statics cannot be solved or the pose is
  not reachable.

In JSON every non-finite number is null.

The grids are lists of rows: row j is the second axis' j-th value, column i the first axis'.
"""
from __future__ import annotations

import math

import numpy as np

from ..config import Config
from ..model.geometry import VERTICAL_LINK_TOL, Geometry, StaticsModel, force_systems
from ..model.geometry import condition_numbers_fast as cond_2norm
from ..model.hydraulics import load_margins
from ..model.kinematics import length_range
from ..model.pose import POSE_FIELDS, POSE_UNITS
from ..model.statics import COND_SOLVE_LIMIT, Payload

__all__ = ["PLANES", "MIN_RESOLUTION", "MAX_RESOLUTION", "XY_SPAN_STROKES", "Z_SPAN_STROKES", "ANGLE_SPAN_DEG",
           "cond_and_margin", "plane_axes", "workspace_map"]

#: The planes of a map: name → the two pose variables it varies.
PLANES = {"xy": ("x", "y"), "xz": ("x", "z"), "yz": ("y", "z"), "alpha-beta": ("alpha", "beta")}
#: Values per axis, inclusive bounds.
MIN_RESOLUTION, MAX_RESOLUTION = 10, 200
#: Half span of x and y around the neutral pose, in link strokes.
XY_SPAN_STROKES = 1.2
#: Half span of z around the neutral pose, in link strokes.
Z_SPAN_STROKES = 0.75
#: Half span of alpha and beta around the neutral pose, degrees.
ANGLE_SPAN_DEG = 60.0


def _span(cfg: Config, name: str) -> tuple[float, float]:
    """The (low, high) values of one axis, in the interfaces' units (cm, deg)."""
    links = cfg.links
    stroke = links.max_length_cm - links.min_length_cm
    centre = float(cfg.motion.neutral_pose[POSE_FIELDS.index(name)])
    if name in ("x", "y"):
        half = XY_SPAN_STROKES * stroke
    elif name == "z":
        half = Z_SPAN_STROKES * stroke
    else:
        half = ANGLE_SPAN_DEG
    return centre - half, centre + half


def plane_axes(cfg: Config, plane: str, resolution: int) -> list[dict]:
    """The two axes of `plane`: [{"name", "unit", "values": [resolution values]}]."""
    axes = []
    for name in PLANES[plane]:
        lo, hi = _span(cfg, name)
        axes.append({"name": name, "unit": POSE_UNITS[name], "values": np.linspace(lo, hi, resolution).tolist()})
    return axes


def _grid_poses(plane: str, axes: list[dict], at_deg: np.ndarray) -> np.ndarray:
    """(n², 6) poses in cm and rad: `at_deg` (cm, deg) with the plane's two variables over the grid,
    the first axis varying fastest."""
    a, b = (np.asarray(ax["values"]) for ax in axes)
    ja, jb = (POSE_FIELDS.index(n) for n in PLANES[plane])
    poses = np.tile(np.asarray(at_deg, float), (a.size * b.size, 1))
    poses[:, ja] = np.tile(a, b.size)
    poses[:, jb] = np.repeat(b, a.size)
    poses[:, 3:] = np.radians(poses[:, 3:])
    return poses


def _rows(values: np.ndarray, n: int, digits: int) -> list[list[float | None]]:
    """n rows of n values, rounded, non-finite as None."""
    out = np.round(values, digits).reshape(n, n).tolist()
    if np.isfinite(values).all():
        return out
    return [[v if math.isfinite(v) else None for v in row] for row in out]


def cond_and_margin(cfg: Config, D: np.ndarray, p: np.ndarray, vertical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cond(D) (inf: singular or a vertical link) and the smallest load margin (kgf, NaN where D
    cannot be solved) of each pose's force system D f = p, eq. (31)/(33)."""
    cond = cond_2norm(D) if D.shape[0] else np.empty(0)
    solvable = (cond < COND_SOLVE_LIMIT) & ~vertical
    forces = np.full(p.shape, np.nan)
    if solvable.any():
        forces[solvable] = np.linalg.solve(D[solvable], p[solvable][..., None])[..., 0]
    push, pull = load_margins(forces, cfg.actuator)
    return np.where(solvable, cond, np.inf), np.minimum(push, pull).min(axis=1)


def workspace_map(cfg: Config, geom: Geometry, payload: Payload | None, at_deg, plane: str,
                  resolution: int) -> dict:
    """The map of `plane` through the pose `at_deg` (6 values, cm and deg) with `payload` (None:
    the bare platform), `resolution` values per axis (see the module docstring). ValueError for a
    plane or resolution out of range (the server checks them first, naming the field)."""
    if plane not in PLANES:
        raise ValueError(f"plane must be one of {', '.join(PLANES)}, got {plane!r}")
    if not MIN_RESOLUTION <= int(resolution) <= MAX_RESOLUTION:
        raise ValueError(f"resolution must be in [{MIN_RESOLUTION}, {MAX_RESOLUTION}], got {resolution}")
    n = int(resolution)
    payload = payload if payload is not None else Payload()
    axes = plane_axes(cfg, plane, n)
    poses = _grid_poses(plane, axes, at_deg)
    lengths, D, p, h = force_systems(StaticsModel.build(cfg, geom, payload), poses)
    lo, hi = length_range(cfg.links)
    reachable = ((lengths >= lo) & (lengths <= hi)).all(axis=1)
    cond, margin = cond_and_margin(cfg, D[reachable], p[reachable], (h[reachable] < VERTICAL_LINK_TOL).any(axis=1))
    cond_all = np.full(poses.shape[0], np.nan)
    margin_all = np.full(poses.shape[0], np.nan)
    cond_all[reachable], margin_all[reachable] = cond, margin
    return {
        "plane": plane, "resolution": n, "axes": axes,
        "at": {k: float(v) for k, v in zip(POSE_FIELDS, at_deg)},
        "payload_kgf": payload.weight,
        "length_range_cm": [lo, hi],
        "cond": _rows(cond_all, n, 2), "reachable": reachable.reshape(n, n).tolist(),
        "margin_min_kgf": _rows(margin_all, n, 2),
    }
