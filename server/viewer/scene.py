"""Scene geometry of the 3D view: pure numpy, no viser, no I/O.

Conventions (the viser view draws exactly what these functions return):

- **Units and frames.** The scene's world frame is the base frame {B} (+z up), in **metres**.
  Inputs come in the paper's units (cm, rad, kgf); every position returned here is in metres
  (``*_m``), i.e. cm times :data:`SCENE_M_PER_CM`.
- **Plates** are prisms over the hexagon of the joints B_i / P_i (Table 1 radii and angles).
- **Links** run from B_i to P_i = p + R·P_i (eq. (5)); drawn as instances of one unit cylinder.
- **Force arrows** are parallel to their link, centred beside its midpoint (shifted outwards by
  :data:`ARROW_OFFSET_M`), pointing along f_i·i_i (i_i from B_i to P_i): towards B_i in
  compression (f < 0), away from it in tension (f > 0). Length
  max(|f_i| · :data:`ARROW_M_PER_KGF`, :data:`ARROW_MIN_M`): 0.004 m per kgf, so the paper's
  127.8 kgf is 0.51 m, and no non-zero force is drawn shorter than 0.06 m. A zero or non-finite
  force has no arrow.
- **Force labels** sit beside their arrow's midpoint, a further :data:`LABEL_OFFSET_M` out.
- **Colours.** Links by load margin (:func:`margin_colour`); the platform and the status by the
  console state (:func:`state_style`): neutral for the states of a platform at rest, colour for
  motion, streaming and halts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_core.model.geometry import Geometry, platform_joints, rotation_quaternion

__all__ = [
    "SCENE_M_PER_CM", "ARROW_M_PER_KGF", "ARROW_MIN_M", "ARROW_OFFSET_M", "LABEL_OFFSET_M",
    "COMPRESSION_RGB", "TENSION_RGB", "MARGIN_GREEN_RGB", "MARGIN_AMBER_RGB", "MARGIN_RED_RGB",
    "MARGIN_GREEN_FRACTION", "MARGIN_AMBER_FRACTION", "StateStyle", "STATE_STYLES", "state_style",
    "CameraFit", "arrow_geometry", "fit_camera", "force_label", "force_label_positions",
    "joint_label_positions", "link_instances", "margin_colour", "margin_fraction",
    "platform_height_range", "platform_joints_in_base", "plate_mesh", "quaternion_z_to",
    "ring_segments", "scene_points", "unit_cylinder_mesh", "wxyz_from_angles",
]

#: Scene length unit: metres per cm.
SCENE_M_PER_CM = 0.01
#: Force-arrow scale: metres of arrow per kgf of |f_P_ix|.
ARROW_M_PER_KGF = 0.004
#: Shortest arrow drawn for a non-zero force, m (a 0.5 kgf force stays visible).
ARROW_MIN_M = 0.06
#: Arrow axis to link axis, m (the arrow is not hidden inside the cylinder).
ARROW_OFFSET_M = 0.08
#: Label to arrow axis, m, further out.
LABEL_OFFSET_M = 0.05
#: Arrow colours, RGB 0-255.
COMPRESSION_RGB = (30, 100, 230)
TENSION_RGB = (220, 40, 40)
#: Link colours by load margin, RGB 0-255, and the margin fractions they stand for.
MARGIN_GREEN_RGB = (40, 170, 70)
MARGIN_AMBER_RGB = (255, 176, 0)
MARGIN_RED_RGB = (220, 30, 30)
MARGIN_GREEN_FRACTION = 0.5
MARGIN_AMBER_FRACTION = 0.25

#: Drawing sizes, m.
LINK_RADIUS_M = 0.025
JOINT_RADIUS_M = 0.035
BASE_THICKNESS_M = 0.04
PLATFORM_THICKNESS_M = 0.03
ARROW_SHAFT_RADIUS_M = 0.016
ARROW_HEAD_RADIUS_M = 0.036
ARROW_HEAD_LENGTH_M = 0.07
JOINT_LABEL_OFFSET_M = 0.08
PAYLOAD_RADIUS_M_PER_CBRT_KGF = 0.012


# --------------------------------------------------------------------------- console states

@dataclass(frozen=True)
class StateStyle:
    """How the view shows one console state: platform tint and text colour (RGB 0-255), and
    the words an operator reads."""

    platform_rgb: tuple[int, int, int]
    text_rgb: tuple[int, int, int]
    words: str

    @property
    def text_hex(self) -> str:
        return "#%02x%02x%02x" % self.text_rgb


_NEUTRAL = (170, 175, 190)
_NEUTRAL_TEXT = (60, 64, 72)
#: Every console state the view knows, by name (docs/API.md). At rest: neutral; in motion under the
#: console's control: blue; following an external stream: violet; halted: red.
STATE_STYLES: dict[str, StateStyle] = {
    "idle": StateStyle(_NEUTRAL, _NEUTRAL_TEXT, "idle, valves off"),
    "initial_test": StateStyle((150, 185, 220), (21, 80, 150), "initial test, at rest"),
    "homing": StateStyle((120, 165, 235), (21, 80, 150), "homing to the start pose"),
    "running": StateStyle((95, 150, 235), (13, 71, 161), "trajectory in progress"),
    "done": StateStyle(_NEUTRAL, _NEUTRAL_TEXT, "run done, valves off"),
    "parking": StateStyle((120, 165, 235), (21, 80, 150), "moving to the park pose"),
    "parked": StateStyle(_NEUTRAL, _NEUTRAL_TEXT, "parked, valves off"),
    "moving": StateStyle((95, 150, 235), (13, 71, 161), "moving to a pose"),
    "holding": StateStyle((150, 200, 205), (0, 96, 100), "holding a pose, closed loop"),
    "streaming": StateStyle((175, 130, 225), (94, 53, 177), "streaming targets"),
    "halted": StateStyle((225, 95, 95), (198, 40, 40), "valves off, latched until reset"),
}
_UNKNOWN_STYLE = StateStyle(_NEUTRAL, (230, 81, 0), "unknown state")


def state_style(state: str) -> StateStyle:
    """The style of a console state; an unknown name gets a neutral plate and amber words."""
    style = STATE_STYLES.get(state)
    if style is None:
        return StateStyle(_UNKNOWN_STYLE.platform_rgb, _UNKNOWN_STYLE.text_rgb, f"unknown state {state!r}")
    return style


# --------------------------------------------------------------------------- rotations

def quaternion_z_to(direction: np.ndarray) -> np.ndarray:
    """wxyz of the shortest rotation taking +z onto the unit vector ``direction`` (3,)."""
    d = np.asarray(direction, dtype=float)
    w = 1.0 + d[2]
    if w < 1e-9:                             # d = −z: half turn about x
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([w, -d[1], d[0], 0.0])
    return q / np.linalg.norm(q)


def wxyz_from_angles(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """wxyz of R = Rz(α)·Ry(β)·Rx(γ), eq. (1); angles in rad. Shape (4,), w >= 0."""
    return rotation_quaternion(alpha, beta, gamma)


# --------------------------------------------------------------------------- colours

def margin_fraction(push: np.ndarray, pull: np.ndarray, push_capacity: float,
                    pull_capacity: float) -> np.ndarray:
    """min(push / p_s·a_1, pull / p_s·a_2) per link: 1 unloaded, <= 0 cannot move. Shape (6,)."""
    return np.minimum(np.asarray(push) / push_capacity, np.asarray(pull) / pull_capacity)


def margin_colour(fraction: float) -> tuple[int, int, int]:
    """Link colour for a load-margin fraction: green >= 0.5, amber at 0.25, red <= 0 (linear)."""
    if not math.isfinite(fraction):
        return MARGIN_RED_RGB
    if fraction >= MARGIN_GREEN_FRACTION:
        return MARGIN_GREEN_RGB
    if fraction >= MARGIN_AMBER_FRACTION:
        a, b = MARGIN_AMBER_RGB, MARGIN_GREEN_RGB
        s = (fraction - MARGIN_AMBER_FRACTION) / (MARGIN_GREEN_FRACTION - MARGIN_AMBER_FRACTION)
    elif fraction > 0:
        a, b = MARGIN_RED_RGB, MARGIN_AMBER_RGB
        s = fraction / MARGIN_AMBER_FRACTION
    else:
        return MARGIN_RED_RGB
    return tuple(int(round(a[k] + s * (b[k] - a[k]))) for k in range(3))


# --------------------------------------------------------------------------- meshes

def plate_mesh(corners_cm: np.ndarray, z_bottom_m: float, z_top_m: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """A prism over the convex polygon through ``corners_cm`` (6, 3): vertices (14, 3) m, faces.

    The corners are the joints (they lie on one circle, so the polygon is convex); they are
    sorted by angle, the top and bottom are triangle fans from the centre.
    """
    c = np.asarray(corners_cm, dtype=float) * SCENE_M_PER_CM
    order = np.argsort(np.arctan2(c[:, 1], c[:, 0]))
    ring = c[order, :2]
    n = len(ring)
    top = np.column_stack([ring, np.full(n, z_top_m)])
    bottom = np.column_stack([ring, np.full(n, z_bottom_m)])
    vertices = np.vstack([top, bottom, [[0.0, 0.0, z_top_m]], [[0.0, 0.0, z_bottom_m]]])
    ct, cb = 2 * n, 2 * n + 1
    faces = []
    for k in range(n):
        j = (k + 1) % n
        faces.append((ct, k, j))                     # top, counter-clockwise seen from +z
        faces.append((cb, n + j, n + k))             # bottom, seen from −z
        faces.append((k, n + k, n + j))              # side
        faces.append((k, n + j, j))
    return vertices, np.asarray(faces, dtype=np.uint32)


def ring_segments(radius_cm: float, z_m: float, n: int = 72) -> np.ndarray:
    """Line segments (n, 2, 3) m of a circle of the given radius (cm) in the plane z = z_m."""
    a = np.linspace(0.0, 2 * math.pi, n + 1)
    r = radius_cm * SCENE_M_PER_CM
    pts = np.column_stack([r * np.cos(a), r * np.sin(a), np.full(n + 1, z_m)])
    return np.stack([pts[:-1], pts[1:]], axis=1)


def unit_cylinder_mesh(segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder of radius 1 and height 1 along z, centred at the origin: vertices, faces.

    Caps and side have their own vertices so the shading keeps the edges sharp.
    """
    a = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)])
    n = segments
    side_top = np.column_stack([ring, np.full(n, 0.5)])
    side_bottom = np.column_stack([ring, np.full(n, -0.5)])
    vertices = np.vstack([side_top, side_bottom, side_top, side_bottom, [[0, 0, 0.5]], [[0, 0, -0.5]]])
    ct, cb = 4 * n, 4 * n + 1
    faces = []
    for k in range(n):
        j = (k + 1) % n
        faces += [(k, n + k, n + j), (k, n + j, j)]                  # side
        faces += [(ct, 2 * n + k, 2 * n + j), (cb, 3 * n + j, 3 * n + k)]   # caps
    return vertices, np.asarray(faces, dtype=np.uint32)


# --------------------------------------------------------------------------- links and forces

def platform_joints_in_base(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """P_i in {B}: p + R·P_i, eq. (5); q (6,) cm/rad → (6, 3) cm (no validation: drawing only)."""
    return platform_joints(geom, q)


def link_instances(b_cm: np.ndarray, p_cm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Instance transforms of the six link cylinders from B_i to P_i (both (6, 3) cm, in {B}).

    Returns positions (6, 3) m (midpoints), wxyzs (6, 4) (+z onto B_iP_i), scales (6, 3) m
    (LINK_RADIUS_M, LINK_RADIUS_M, l_i) for :func:`unit_cylinder_mesh`.
    """
    v = p_cm - b_cm
    lengths = np.linalg.norm(v, axis=1)
    d = v / lengths[:, None]
    wxyzs = np.column_stack([1.0 + d[:, 2], -d[:, 1], d[:, 0], np.zeros(len(d))])   # as quaternion_z_to
    norms = np.linalg.norm(wxyzs, axis=1)
    flipped = norms < 1e-9
    wxyzs[flipped] = [0.0, 1.0, 0.0, 0.0]
    norms[flipped] = 1.0
    wxyzs /= norms[:, None]
    scales = np.column_stack([np.full(6, LINK_RADIUS_M), np.full(6, LINK_RADIUS_M),
                              lengths * SCENE_M_PER_CM])
    return 0.5 * (b_cm + p_cm) * SCENE_M_PER_CM, wxyzs, scales


def _outward(mid: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Unit vectors (6, 3) perpendicular to the link directions d, pointing away from the z axis."""
    radial = np.column_stack([mid[:, 0], mid[:, 1], np.zeros(len(mid))])
    radial -= np.einsum("ij,ij->i", radial, d)[:, None] * d
    norm = np.linalg.norm(radial, axis=1, keepdims=True)
    fallback = np.cross(d, [0.0, 0.0, 1.0])
    fallback_norm = np.linalg.norm(fallback, axis=1, keepdims=True)
    fallback = np.where(fallback_norm > 1e-9, fallback / np.maximum(fallback_norm, 1e-12),
                        [1.0, 0.0, 0.0])
    return np.where(norm > 1e-9, radial / np.maximum(norm, 1e-12), fallback)


def arrow_geometry(b_cm: np.ndarray, p_cm: np.ndarray, f_kgf: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Force arrows and their label anchors for the link forces f_kgf (6,), kgf.

    Returns
    -------
    points_m : (6, 2, 3) m, start and end of each arrow in {B} (see the module docstring).
    lengths_m : (6,) m, 0 for a zero or non-finite force (no arrow).
    labels_m : (6, 3) m, where each link's force label goes: beside the arrow's midpoint.
    """
    v = p_cm - b_cm
    d = v / np.linalg.norm(v, axis=1, keepdims=True)
    mid_m = 0.5 * (b_cm + p_cm) * SCENE_M_PER_CM
    out = _outward(mid_m, d)
    f = np.where(np.isfinite(f_kgf), f_kgf, 0.0)
    lengths = np.where(f != 0.0, np.maximum(np.abs(f) * ARROW_M_PER_KGF, ARROW_MIN_M), 0.0)
    half = 0.5 * (np.sign(f) * lengths)[:, None] * d
    centre = mid_m + ARROW_OFFSET_M * out
    points = np.stack([centre - half, centre + half], axis=1)
    return points, lengths, centre + LABEL_OFFSET_M * out


def force_label_positions(b_cm: np.ndarray, p_cm: np.ndarray) -> np.ndarray:
    """Label anchors (6, 3) m of the link forces (beside each link's midpoint, as the arrows)."""
    return arrow_geometry(b_cm, p_cm, np.zeros(6))[2]


def force_label(link: int, f_kgf: float) -> str:
    """Label text of link ``link`` (1-6): 'f1 -112.4 kgf' (negative = compression)."""
    if not math.isfinite(f_kgf):
        return f"f{link} n/a"
    return f"f{link} {f_kgf:+.1f} kgf"


def joint_label_positions(points_cm: np.ndarray, lift_m: float) -> np.ndarray:
    """Joint label anchors (6, 3) m: the joints pushed outwards by JOINT_LABEL_OFFSET_M, lifted."""
    pts = np.asarray(points_cm, dtype=float)
    out = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    return pts * SCENE_M_PER_CM + out * JOINT_LABEL_OFFSET_M + np.array([0.0, 0.0, lift_m])


def payload_sphere(weight_kgf: float, position_cm) -> tuple[float, np.ndarray]:
    """Radius (m) and centre (3,) m in {P} of a payload sphere: volume proportional to weight,
    resting on the top of the platform plate above the mass's position."""
    radius = PAYLOAD_RADIUS_M_PER_CBRT_KGF * weight_kgf ** (1.0 / 3.0)
    centre = np.asarray(position_cm, dtype=float) * SCENE_M_PER_CM
    return radius, centre + np.array([0.0, 0.0, PLATFORM_THICKNESS_M + radius])


# --------------------------------------------------------------------------- camera

def platform_height_range(geom: Geometry, min_length_cm: float, max_length_cm: float
                          ) -> tuple[float, float]:
    """Heights z (cm) of the level platform with every link at its shortest / longest length."""
    horizontal = np.linalg.norm((geom.P - geom.B)[:, :2], axis=1)
    lo = float(np.sqrt(max(min_length_cm ** 2 - float(np.min(horizontal)) ** 2, 0.0)))
    hi = float(np.sqrt(max(max_length_cm ** 2 - float(np.max(horizontal)) ** 2, 0.0)))
    return lo, hi


def scene_points(geom: Geometry, min_length_cm: float, max_length_cm: float) -> np.ndarray:
    """Points (n, 3) m the camera must keep in view: the base plate, the platform joints at the
    lowest and highest level pose, with the arrows' and labels' outward reach around them."""
    lo, hi = platform_height_range(geom, min_length_cm, max_length_cm)
    reach = ARROW_OFFSET_M + LABEL_OFFSET_M
    pts = []
    for ring_cm, z_m in ((geom.B, -BASE_THICKNESS_M), (geom.B, 0.0),
                         (geom.P, lo * SCENE_M_PER_CM), (geom.P, hi * SCENE_M_PER_CM)):
        xy = ring_cm[:, :2] * SCENE_M_PER_CM
        xy = xy + reach * xy / np.linalg.norm(xy, axis=1, keepdims=True)
        pts.append(np.column_stack([xy, np.full(len(xy), z_m)]))
    return np.vstack(pts)


@dataclass(frozen=True)
class CameraFit:
    """A camera that frames a set of points: position and look-at (m), vertical FOV (rad)."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov_rad: float


def fit_camera(points_m: np.ndarray, *, azimuth_deg: float = -50.0, elevation_deg: float = 22.0,
               fov_deg: float = 40.0, aspect: float = 4 / 3, margin: float = 1.08) -> CameraFit:
    """The closest camera looking from (azimuth, elevation) at the point of the z axis halfway up the points that keeps
    every point inside a perspective frustum of vertical FOV ``fov_deg`` and width/height
    ``aspect``, with ``margin`` (> 1) of slack. +z is up.

    For a point at (x, y) across and z towards the camera (relative to the look-at point), it is
    in view when |x| <= (d − z)·tan(h/2) and |y| <= (d − z)·tan(v/2); d is the smallest such.
    """
    pts = np.asarray(points_m, dtype=float)
    centre = np.array([0.0, 0.0, 0.5 * (pts[:, 2].min() + pts[:, 2].max())])
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    back = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    rel = pts - centre
    x, y, z = rel @ right, rel @ up, rel @ back
    tv = math.tan(math.radians(fov_deg) / 2)
    th = tv * aspect
    d = float(np.max(np.maximum(z + np.abs(x) / th, z + np.abs(y) / tv))) * margin
    return CameraFit(tuple((centre + d * back).tolist()), tuple(centre.tolist()), math.radians(fov_deg))
