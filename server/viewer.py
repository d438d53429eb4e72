"""The viser 3D view of the platform (issue 4, "3D view (viser)").

What the view shows, and the conventions it uses:

- **Units and frames.** The viser world frame is the base frame {B} (+z up), in **metres**:
  every position in cm is multiplied by :data:`SCENE_M_PER_CM` (0.01) so the default camera
  frames the 1-2 m platform comfortably. Angles arrive in degrees (API.md) and are converted
  to radians before :func:`control_core.kinematics.rotation_matrix`.
- **Plates.** Base and upper platform are hexagonal plates whose corners are the joints B_i
  and P_i of :meth:`Geometry.from_config` (Table 1 radii R_B, R_P and angles θ_B, θ_P), with a
  thin ring at the radius itself. The platform node's pose is the *estimated* pose of the
  telemetry frame; the joints P_i, their labels and the payload spheres are its children, so
  they move with it.
- **Links** are cylinders from B_i to P_i (in {B}: p + R·P_i, eq. (5)): the six instances of
  one batched mesh ``/links`` (one pose message per frame for all six), coloured by their load
  margin (:func:`margin_colour`): green while min(push/p_s·a_1, pull/p_s·a_2) >= 50 % of the
  capacity, amber at 25 %, red at 0 % and below (linear in between). push and pull are the
  radicands of eq. (43)/(44) (``hydraulics.load_margins``), in kgf.
- **Force arrows.** One arrow per link, parallel to the link and centred beside its midpoint
  (offset outwards so it is not hidden inside the cylinder). Its length is
  |f_P_ix| · :data:`ARROW_CM_PER_KGF` (0.4 cm per kgf, so the paper's 127.8 kgf is 51 cm);
  it points the way the platform pushes the link: towards B_i (blue, :data:`COMPRESSION_RGB`)
  for compression (f < 0), away from B_i (red, :data:`TENSION_RGB`) for tension (f > 0). The
  label by the foot of the link reads ``f<i> <value> kgf`` (fixed in {B}, so it stays readable
  while the platform moves).
- **Ghost.** The commanded pose (``pose_cmd``) as a translucent platform plate, hidden while the
  frame carries none.
- **Payload** point masses as spheres at their {P} positions (children of the platform), volume
  proportional to weight: radius = :data:`PAYLOAD_RADIUS_CM_PER_CBRT_KGF` · w^(1/3) cm.
- **Status.** The console state and cond(D) in the GUI panel and as a 3D label; shown in red
  from :data:`COND_WARN_FRACTION` (80 %) of ``cond_halt`` on.
- **HALT** button in the GUI panel: calls ``halt("operator halt (3D view)")`` from viser's
  thread pool.

Security: viser has no authentication. The server binds 127.0.0.1 by default, the share button
is hidden and the share-tunnel request handler is removed, so no client can open a public
tunnel. The update thread never runs inside the control cycle: it only calls ``snapshot()``,
which returns a copy of the loop's latest frame.
"""
from __future__ import annotations

import html
import logging
import math
import threading
import time
from collections import deque
from typing import Any, Callable

import numpy as np
import viser
import viser.transforms as vtf
from viser import _messages as viser_messages

from control_core.config import Config
from control_core.errors import PayloadError
from control_core.hydraulics import load_margins
from control_core.kinematics import Geometry, rotation_matrix
from control_core.statics import Payload

log = logging.getLogger(__name__)

#: Scene length unit: metres per cm.
SCENE_M_PER_CM = 0.01
#: Force-arrow scale: arrow length in cm per kgf of |f_P_ix|.
ARROW_CM_PER_KGF = 0.4
#: Arrow colours, RGB 0-255.
COMPRESSION_RGB = (30, 100, 230)
TENSION_RGB = (220, 40, 40)
#: Link colours by load margin, RGB 0-255, and the margin fractions they stand for.
MARGIN_GREEN_RGB = (40, 170, 70)
MARGIN_AMBER_RGB = (255, 176, 0)
MARGIN_RED_RGB = (220, 30, 30)
MARGIN_GREEN_FRACTION = 0.5
MARGIN_AMBER_FRACTION = 0.25
#: cond(D) is shown in red from this fraction of cond_halt on.
COND_WARN_FRACTION = 0.8
#: The reason the HALT button passes to halt().
HALT_REASON = "operator halt (3D view)"

#: Drawing sizes, cm.
LINK_RADIUS_CM = 2.5
JOINT_RADIUS_CM = 3.5
BASE_THICKNESS_CM = 4.0
PLATFORM_THICKNESS_CM = 3.0
ARROW_SHAFT_RADIUS_CM = 1.6
ARROW_HEAD_RADIUS_CM = 3.6
ARROW_HEAD_LENGTH_CM = 7.0
ARROW_OFFSET_CM = 8.0            # arrow axis to link axis
PAYLOAD_RADIUS_CM_PER_CBRT_KGF = 1.2

_BASE_RGB = (110, 110, 120)
_PLATFORM_RGB = (170, 175, 190)
_GHOST_RGB = (120, 200, 255)
_GHOST_OPACITY = 0.3
_PAYLOAD_RGB = (90, 60, 40)
_JOINT_RGB = (60, 60, 60)
_STATUS_OK_COLOUR = "#1b5e20"
_STATUS_WARN_COLOUR = "#d32f2f"
_POSE_KEYS = ("x", "y", "z", "alpha", "beta", "gamma")
#: The frame keys the scene shows; a frame equal to the last one on these is not re-applied.
_SCENE_KEYS = ("pose", "pose_cmd", "f", "margins", "payload", "state", "cond", "cond_halt",
               "warnings", "halt_reason")


# --------------------------------------------------------------------------- pure helpers

def pose_from_document(doc: Any) -> np.ndarray | None:
    """API.md Pose {"x","y","z" cm, "alpha","beta","gamma" deg} → (6,) cm/rad, or None when
    absent or not six finite numbers."""
    if not isinstance(doc, dict):
        return None
    try:
        q = np.array([float(doc[k]) for k in _POSE_KEYS])
    except (KeyError, TypeError, ValueError):
        return None
    if not np.all(np.isfinite(q)):
        return None
    q[3:] = np.radians(q[3:])
    return q


def _vector(frame: dict, key: str, shape: tuple[int, ...]) -> np.ndarray | None:
    """frame[key] as a float array of the given shape (NaN allowed), or None."""
    value = frame.get(key)
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == shape else None


def _float(frame: dict, key: str) -> float | None:
    value = frame.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value)


def quaternion_z_to(direction: np.ndarray) -> np.ndarray:
    """wxyz of the shortest rotation taking +z onto the unit vector ``direction`` (3,)."""
    d = np.asarray(direction, dtype=float)
    w = 1.0 + d[2]
    if w < 1e-9:                             # d = −z: half turn about x
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([w, -d[1], d[0], 0.0])
    return q / np.linalg.norm(q)


def wxyz_from_angles(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """wxyz of R = Rz(α)·Ry(β)·Rx(γ), eq. (1); angles in rad."""
    return vtf.SO3.from_matrix(rotation_matrix(alpha, beta, gamma)).wxyz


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


def plate_mesh(corners_cm: np.ndarray, z_bottom_cm: float, z_top_cm: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """A prism over the convex polygon through ``corners_cm`` (6, 3): vertices (14, 3) m, faces.

    The corners are the joints (they lie on one circle, so the polygon is convex); they are
    sorted by angle, the top and bottom are triangle fans from the centre.
    """
    c = np.asarray(corners_cm, dtype=float)
    order = np.argsort(np.arctan2(c[:, 1], c[:, 0]))
    ring = c[order, :2]
    n = len(ring)
    top = np.column_stack([ring, np.full(n, z_top_cm)])
    bottom = np.column_stack([ring, np.full(n, z_bottom_cm)])
    vertices = np.vstack([top, bottom, [[0.0, 0.0, z_top_cm]], [[0.0, 0.0, z_bottom_cm]]])
    ct, cb = 2 * n, 2 * n + 1
    faces = []
    for k in range(n):
        j = (k + 1) % n
        faces.append((ct, k, j))                     # top, counter-clockwise seen from +z
        faces.append((cb, n + j, n + k))             # bottom, seen from −z
        faces.append((k, n + k, n + j))              # side
        faces.append((k, n + j, j))
    return vertices * SCENE_M_PER_CM, np.asarray(faces, dtype=np.uint32)


def ring_segments(radius_cm: float, z_cm: float, n: int = 72) -> np.ndarray:
    """Line segments (n, 2, 3) m of a circle of the given radius in the plane z = z_cm."""
    a = np.linspace(0.0, 2 * math.pi, n + 1)
    pts = np.column_stack([radius_cm * np.cos(a), radius_cm * np.sin(a), np.full(n + 1, z_cm)])
    return np.stack([pts[:-1], pts[1:]], axis=1) * SCENE_M_PER_CM


def platform_joints_in_base(geom: Geometry, q: np.ndarray) -> np.ndarray:
    """P_i in {B}: p + R·P_i, eq. (5); q (6,) cm/rad → (6, 3) cm."""
    R = rotation_matrix(q[3], q[4], q[5])
    return q[:3] + geom.P @ R.T


def force_arrow_points(b_cm: np.ndarray, p_cm: np.ndarray, f_kgf: np.ndarray) -> np.ndarray:
    """Arrow start/end points (6, 2, 3) cm for the link forces f_kgf (6,).

    Arrow i is parallel to link i, centred on the link midpoint shifted outwards by
    ARROW_OFFSET_CM, of length |f_i|·ARROW_CM_PER_KGF, pointing along f_i·i_i (i_i from B_i to
    P_i): towards B_i in compression (f < 0), away from it in tension. A non-finite force gives a
    zero-length arrow.
    """
    v = p_cm - b_cm
    d = v / np.linalg.norm(v, axis=1, keepdims=True)
    mid = 0.5 * (b_cm + p_cm)
    radial = np.column_stack([mid[:, 0], mid[:, 1], np.zeros(len(mid))])
    radial -= np.einsum("ij,ij->i", radial, d)[:, None] * d
    norm = np.linalg.norm(radial, axis=1, keepdims=True)
    fallback = np.cross(d, [0.0, 0.0, 1.0])
    fallback_norm = np.linalg.norm(fallback, axis=1, keepdims=True)
    fallback = np.where(fallback_norm > 1e-9, fallback / np.maximum(fallback_norm, 1e-12),
                        [1.0, 0.0, 0.0])
    out = np.where(norm > 1e-9, radial / np.maximum(norm, 1e-12), fallback)
    f = np.where(np.isfinite(f_kgf), f_kgf, 0.0)
    half = 0.5 * ARROW_CM_PER_KGF * f[:, None] * d
    centre = mid + ARROW_OFFSET_CM * out
    return np.stack([centre - half, centre + half], axis=1)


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


def link_instances(b_cm: np.ndarray, p_cm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Instance transforms of the six link cylinders from B_i to P_i (both (6, 3) cm, in {B}).

    Returns positions (6, 3) m (midpoints), wxyzs (6, 4) (+z onto B_iP_i), scales (6, 3) m
    (LINK_RADIUS_CM, LINK_RADIUS_CM, l_i) for :func:`unit_cylinder_mesh`.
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
    scales = np.column_stack([np.full(6, LINK_RADIUS_CM), np.full(6, LINK_RADIUS_CM), lengths])
    return 0.5 * (b_cm + p_cm) * SCENE_M_PER_CM, wxyzs, scales * SCENE_M_PER_CM


def force_label(link: int, f_kgf: float) -> str:
    """Label text of link ``link`` (1-6): 'f1 -112.4 kgf' (negative = compression)."""
    if not math.isfinite(f_kgf):
        return f"f{link} n/a"
    return f"f{link} {f_kgf:+.1f} kgf"


# --------------------------------------------------------------------------- the view

class Viewer:
    """The viser 3D view, updated from telemetry frames at ``rate_hz`` in its own thread.

    Parameters
    ----------
    cfg : the platform config (geometry, actuator capacities, default cond_halt).
    snapshot : returns the latest telemetry frame (API.md websocket frame plus "run_id",
        "halt_reason", "margins", "pose_cmd", "payload", "cond_halt"); must be cheap and never
        block on the control cycle.
    halt : called with HALT_REASON when the operator presses HALT in the viser panel.
    host, port : where viser listens; viser moves to the next free port when ``port`` is busy
        (``port=0``: any free port) — read :attr:`port`.
    rate_hz : update rate of the scene, Hz.
    """

    def __init__(self, cfg: Config, snapshot: Callable[[], dict], halt: Callable[[str], None],
                 host: str = "127.0.0.1", port: int = 8080, rate_hz: float = 30.0):
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and 0 < rate_hz <= 240):
            raise ValueError(f"viewer rate_hz must be in (0, 240] Hz, got {rate_hz!r}")
        self._cfg = cfg
        self._snapshot = snapshot
        self._halt = halt
        self._host = host
        self._requested_port = port
        self._rate_hz = float(rate_hz)
        self._geom = Geometry.from_config(cfg)
        self._push_capacity = cfg.actuator.push_capacity
        self._pull_capacity = cfg.actuator.pull_capacity

        self._server: viser.ViserServer | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.RLock()
        self._h: dict[str, Any] = {}
        self._payload_key: tuple | None = None
        self._payload_nodes: list[tuple[Any, Any, float]] = []   # (sphere, label, weight)
        self._pose: np.ndarray | None = None
        self._forces = np.full(6, np.nan)
        self._fractions = np.full(6, np.nan)
        self._status: dict[str, Any] = {}
        self._frames = 0
        self._skipped = 0
        self._last_key: str | None = None
        self._payload_repr: str | None = None
        self._sent: dict[tuple, Any] = {}
        self._update_s: deque[float] = deque(maxlen=1000)
        self._update_t: deque[float] = deque(maxlen=1000)
        self._snapshot_errors = 0
        self._last_error_log = 0.0
        self._halt_presses = 0

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "Viewer":
        """Start the viser server on host:port, build the scene, start the update thread."""
        with self._lock:
            if self._server is not None:
                return self
            server = viser.ViserServer(host=self._host, port=self._requested_port,
                                       label="Stewart platform", verbose=False)
            self._server = server
            try:
                self._disable_sharing(server)
                self._build_scene(server)
                self._build_gui(server)
            except Exception:
                server.stop()
                self._server = None
                raise
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="viser-view-update", daemon=True)
        self._thread.start()
        log.info("3D view (viser) on %s", self.url)
        return self

    def stop(self) -> None:
        """Stop the update thread (bounded join) and the viser server. Idempotent."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=5.0)
        with self._lock:
            server, self._server = self._server, None
            if server is not None:
                server.stop()

    @property
    def port(self) -> int:
        """The port viser really listens on (it moves on when the requested one is busy)."""
        if self._server is None:
            raise RuntimeError("the 3D view is not started")
        return self._server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self._host}:{self.port}"

    @property
    def server(self) -> viser.ViserServer:
        """The underlying ViserServer (for tests and embedding)."""
        if self._server is None:
            raise RuntimeError("the 3D view is not started")
        return self._server

    # ------------------------------------------------------------------ scene construction

    @staticmethod
    def _disable_sharing(server: viser.ViserServer) -> None:
        """Hide the share button and drop the share-tunnel request handler.

        Hiding the button alone would leave any websocket client able to ask for a public tunnel
        (ShareUrlRequest): the handler is removed from viser's websocket server too.
        """
        server.gui.configure_theme(show_share_button=False, control_width="medium")
        ws = server._websock_server
        for message_cls in (viser_messages.ShareUrlRequest,):
            if message_cls in ws._incoming_handlers:
                ws.unregister_handler(message_cls)


    @staticmethod
    def _add_joints(scene, parent: str, letter: str, points: np.ndarray, lift: float) -> list:
        """Joints `letter`1-6 (numbered as in the paper) as spheres with labels, under `parent`;
        points (6, 3) cm in the parent's frame; labels pushed outwards and `lift` m up."""
        s = SCENE_M_PER_CM
        joints = []
        for i in range(6):
            pos = points[i] * s
            out = points[i] / np.linalg.norm(points[i])
            name = f"{letter}{i + 1}"
            sphere = scene.add_icosphere(f"{parent}/joints/{name}", radius=JOINT_RADIUS_CM * s,
                                         color=_JOINT_RGB, position=pos)
            label = scene.add_label(f"{parent}/joint_labels/{name}", name,
                                    position=pos + out * 0.08 + np.array([0.0, 0.0, lift]),
                                    anchor="center-center")
            joints.append((sphere, label))
        return joints

    def _build_scene(self, server: viser.ViserServer) -> None:
        s = SCENE_M_PER_CM
        g = self._geom
        scene = server.scene
        h = self._h
        server.initial_camera.position = (1.8, -1.9, 1.35)
        server.initial_camera.look_at = (0.0, 0.0, 0.45)
        scene.set_up_direction("+z")

        h["base"] = scene.add_frame("/base", show_axes=True, axes_length=0.25, axes_radius=0.006)
        v, f = plate_mesh(g.B, -BASE_THICKNESS_CM, 0.0)
        h["base_plate"] = scene.add_mesh_simple("/base/plate", v, f, color=_BASE_RGB,
                                                side="double", flat_shading=True)
        h["base_ring"] = scene.add_line_segments("/base/ring", ring_segments(g.base_radius, 0.0),
                                                 _BASE_RGB, thickness=0.004)
        h["base_joints"] = self._add_joints(scene, "/base", "B", g.B, lift=0.0)

        q0 = np.array([0.0, 0.0, 0.5 * (self._cfg.links.min_length_cm + self._cfg.links.max_length_cm),
                       0.0, 0.0, 0.0])
        h["platform"] = scene.add_frame("/platform", show_axes=True, axes_length=0.2,
                                        axes_radius=0.005, position=q0[:3] * s)
        v, f = plate_mesh(g.P, 0.0, PLATFORM_THICKNESS_CM)
        h["platform_plate"] = scene.add_mesh_simple("/platform/plate", v, f, color=_PLATFORM_RGB,
                                                    side="double", flat_shading=True)
        h["platform_ring"] = scene.add_line_segments(
            "/platform/ring", ring_segments(g.platform_radius, PLATFORM_THICKNESS_CM),
            _PLATFORM_RGB, thickness=0.004)
        h["platform_joints"] = self._add_joints(scene, "/platform", "P", g.P, lift=0.04)

        h["ghost"] = scene.add_frame("/ghost", show_axes=False, visible=False, position=q0[:3] * s)
        h["ghost_plate"] = scene.add_mesh_simple("/ghost/plate", v, f, color=_GHOST_RGB,
                                                 opacity=_GHOST_OPACITY, side="double",
                                                 cast_shadow=False, receive_shadow=False)

        # The six links are one batched mesh of six cylinder instances: one message per frame
        # for their poses instead of eighteen.
        p_world = platform_joints_in_base(g, q0)
        cv, cf = unit_cylinder_mesh()
        positions, wxyzs, scales = link_instances(g.B, p_world)
        h["links"] = scene.add_batched_meshes_simple(
            "/links", cv, cf, batched_wxyzs=wxyzs, batched_positions=positions,
            batched_scales=scales, batched_colors=np.tile(MARGIN_GREEN_RGB, (6, 1)).astype(np.uint8),
            lod="off", flat_shading=False)
        scene.add_frame("/forces", show_axes=False)
        scene.add_frame("/force_labels", show_axes=False)
        h["arrows"], h["force_labels"] = [], []
        zero_points = np.zeros((1, 2, 3))
        for i in range(6):
            h["arrows"].append(scene.add_arrows(
                f"/forces/f{i + 1}", zero_points, np.array([COMPRESSION_RGB], dtype=np.uint8),
                shaft_radius=ARROW_SHAFT_RADIUS_CM * s, head_radius=ARROW_HEAD_RADIUS_CM * s,
                head_length=0.0, visible=False))
            # Beside the foot of link i, fixed in {B}: the numbers stay put while the links move.
            out = g.B[i] / np.linalg.norm(g.B[i])
            h["force_labels"].append(scene.add_label(
                f"/force_labels/f{i + 1}", force_label(i + 1, math.nan), anchor="center-left",
                position=(g.B[i] + 14.0 * out + np.array([0.0, 0.0, 18.0])) * s))
        top = self._cfg.links.max_length_cm + 25.0
        h["status_label"] = scene.add_label("/status", "state: (no telemetry yet)",
                                            position=(0.0, 0.0, top * s), anchor="bottom-center",
                                            font_screen_scale=1.2)

    def _build_gui(self, server: viser.ViserServer) -> None:
        gui = server.gui
        h = self._h
        h["halt_button"] = gui.add_button("HALT", color="red", icon=viser.Icon.HAND_STOP,
                                          hint="Emergency halt: valves to zero, latched")
        h["halt_button"].on_click(self._on_halt_click)
        h["status_html"] = gui.add_html(self._status_html("(no telemetry yet)", None, None, [], None))
        h["legend"] = gui.add_markdown(
            f"**Force arrows**: {ARROW_CM_PER_KGF:g} cm per kgf of |f_P_ix|; blue = compression "
            f"(f < 0), red = tension. **Links**: load margin min(push, pull) / capacity, green "
            f">= {MARGIN_GREEN_FRACTION:.0%}, amber {MARGIN_AMBER_FRACTION:.0%}, red 0 %. "
            f"**Ghost**: commanded pose. Scene in metres.")

    def _on_halt_click(self, _event: Any) -> None:
        """HALT pressed in the viser panel (runs in viser's thread pool)."""
        self._halt_presses += 1
        log.warning("HALT pressed in the 3D view")
        try:
            self._halt(HALT_REASON)
        except Exception:
            log.exception("halt() from the 3D view failed")

    # ------------------------------------------------------------------ updates

    def _run(self) -> None:
        period = 1.0 / self._rate_hz
        deadline = time.perf_counter()
        while not self._stop.is_set():
            try:
                frame = self._snapshot()
                if frame is not None:
                    self.update_once(frame)
            except Exception:
                self._snapshot_errors += 1
                now = time.monotonic()
                if now - self._last_error_log > 5.0:
                    self._last_error_log = now
                    log.exception("3D view update failed (%d so far)", self._snapshot_errors)
            deadline += period
            delay = deadline - time.perf_counter()
            if delay < 0:                 # late: drop the missed frames, never catch up in a burst
                deadline = time.perf_counter()
                delay = 0.0
            self._stop.wait(delay)

    def update_once(self, frame: dict) -> None:
        """Apply one telemetry frame to the scene, in one atomic batch (synchronous)."""
        if not isinstance(frame, dict):
            raise TypeError(f"a telemetry frame is a dict, got {type(frame).__name__}")
        t0 = time.perf_counter()
        with self._lock:
            server = self._server
            if server is None:
                raise RuntimeError("the 3D view is not started: call start() first")
            # An idle or halted console sends the same frame over and over: nothing to redraw.
            key = repr([frame.get(k) for k in _SCENE_KEYS])
            self._frames += 1
            self._update_t.append(t0)
            if key == self._last_key:
                self._skipped += 1
                return
            with server.atomic():
                self._apply(frame)
            self._last_key = key
            self._update_s.append(time.perf_counter() - t0)

    def _apply(self, frame: dict) -> None:
        s = SCENE_M_PER_CM
        h = self._h
        g = self._geom

        q = pose_from_document(frame.get("pose"))
        if q is not None:
            self._pose = q
        q = self._pose
        if q is not None:
            self._set("platform", "position", q[:3] * s)
            self._set("platform", "wxyz", wxyz_from_angles(*q[3:]))

        q_cmd = pose_from_document(frame.get("pose_cmd"))
        if q_cmd is not None:
            self._set("ghost", "position", q_cmd[:3] * s)
            self._set("ghost", "wxyz", wxyz_from_angles(*q_cmd[3:]))
        self._set("ghost", "visible", q_cmd is not None)

        f = _vector(frame, "f", (6,))
        f = np.full(6, np.nan) if f is None else f
        self._forces = f
        margins = _vector(frame, "margins", (6, 2))
        if margins is not None:
            push, pull = margins[:, 0], margins[:, 1]
        else:
            push, pull = load_margins(f, self._cfg.actuator)
        self._fractions = margin_fraction(push, pull, self._push_capacity, self._pull_capacity)

        if q is not None:
            p_world = platform_joints_in_base(g, q)
            self._update_links(g.B, p_world, f)

        self._update_payload(frame.get("payload"))
        self._update_status(frame)

    def _set(self, which: str | tuple[str, int], prop: str, value: Any) -> None:
        """Assign a handle property only when it differs from what was last sent.

        viser compares too, but only after casting the value against the props' type hints
        (~20 µs per assignment): with forty assignments a frame, skipping the unchanged ones
        here halves the cost of a frame, and with it the GIL time taken from the control loop.
        """
        key = (which, prop)
        old = self._sent.get(key)
        if old is not None:
            same = np.array_equal(old, value) if isinstance(value, np.ndarray) else old == value
            if same:
                return
        handle = self._h[which[0]][which[1]] if isinstance(which, tuple) else self._h[which]
        setattr(handle, prop, value)
        self._sent[key] = value.copy() if isinstance(value, np.ndarray) else value

    def _update_links(self, b: np.ndarray, p: np.ndarray, f: np.ndarray) -> None:
        s = SCENE_M_PER_CM
        h = self._h
        positions, wxyzs, scales = link_instances(b, p)
        self._set("links", "batched_positions", positions.astype(np.float32))
        self._set("links", "batched_wxyzs", wxyzs.astype(np.float32))
        self._set("links", "batched_scales", scales.astype(np.float32))
        self._set("links", "batched_colors",
                  np.array([margin_colour(float(x)) for x in self._fractions], dtype=np.uint8))

        points = force_arrow_points(b, p, f)
        for i in range(6):
            finite = bool(np.isfinite(f[i]))
            length_cm = abs(float(f[i])) * ARROW_CM_PER_KGF if finite else 0.0
            if finite and length_cm > 0.0:
                self._set(("arrows", i), "points", (points[i:i + 1] * s).astype(np.float32))
                self._set(("arrows", i), "colors",
                          np.array([COMPRESSION_RGB if f[i] < 0 else TENSION_RGB], dtype=np.uint8))
                # The head is part of the arrow's length: a short arrow gets a short head.
                self._set(("arrows", i), "head_length",
                          float(min(ARROW_HEAD_LENGTH_CM, 0.5 * length_cm) * s))
            self._set(("arrows", i), "visible", finite and length_cm > 0.0)
            self._set(("force_labels", i), "text", force_label(i + 1, float(f[i])))

    def _update_payload(self, doc: Any) -> None:
        if doc is None:
            return
        doc_repr = repr(doc)
        if doc_repr == self._payload_repr:
            return
        self._payload_repr = doc_repr
        try:
            payload = Payload.from_document(doc)
        except PayloadError as exc:
            log.debug("3D view: payload ignored: %s", exc)
            return
        key = tuple((m.weight_kgf, m.position_cm) for m in payload.masses)
        if key == self._payload_key:
            return
        self._payload_key = key
        for sphere, label, _w in self._payload_nodes:
            sphere.remove()
            label.remove()
        self._payload_nodes = []
        scene = self.server.scene
        s = SCENE_M_PER_CM
        for k, m in enumerate(payload.masses):
            pos = np.asarray(m.position_cm) * s
            radius = PAYLOAD_RADIUS_CM_PER_CBRT_KGF * m.weight_kgf ** (1.0 / 3.0) * s
            centre = pos + np.array([0.0, 0.0, PLATFORM_THICKNESS_CM * s + radius])
            sphere = scene.add_icosphere(f"/platform/payload/m{k + 1}", radius=radius,
                                         color=_PAYLOAD_RGB, position=centre)
            label = scene.add_label(f"/platform/payload_labels/m{k + 1}", f"{m.weight_kgf:g} kgf",
                                    position=centre + np.array([0.0, 0.0, radius + 0.02]),
                                    anchor="bottom-center")
            self._payload_nodes.append((sphere, label, m.weight_kgf))

    @staticmethod
    def _status_html(state: str, cond: float | None, cond_halt: float | None, warnings: list[str],
                     halt_reason: str | None) -> str:
        near = cond is not None and cond_halt is not None and (
            not math.isfinite(cond) or cond >= COND_WARN_FRACTION * cond_halt)
        colour = _STATUS_WARN_COLOUR if near else _STATUS_OK_COLOUR
        state_colour = _STATUS_WARN_COLOUR if state == "halted" else "inherit"
        cond_text = "n/a" if cond is None else f"{cond:.1f}"
        halt_text = "n/a" if cond_halt is None else f"{cond_halt:g}"
        parts = [
            '<div style="font-family: sans-serif; line-height: 1.5">',
            f'<div>State: <b style="color: {state_colour}">{html.escape(state)}</b></div>',
            f'<div>cond(D): <b style="color: {colour}">{cond_text}</b> '
            f'(halt at {halt_text})</div>',
        ]
        if halt_reason:
            parts.append(f'<div style="color: {_STATUS_WARN_COLOUR}">Halt: {html.escape(halt_reason)}</div>')
        for w in warnings[:5]:
            parts.append(f'<div style="color: #e65100">&#9888; {html.escape(str(w))}</div>')
        parts.append("</div>")
        return "".join(parts)

    def _update_status(self, frame: dict) -> None:
        state = frame.get("state")
        state = state if isinstance(state, str) else "unknown"
        cond = _float(frame, "cond")
        cond_halt = _float(frame, "cond_halt")
        if cond_halt is None:
            cond_halt = float(self._cfg.safety.cond_halt)
        warnings = frame.get("warnings")
        warnings = [str(w) for w in warnings] if isinstance(warnings, list) else []
        halt_reason = frame.get("halt_reason")
        halt_reason = halt_reason if isinstance(halt_reason, str) else None
        near = cond is not None and (not math.isfinite(cond) or cond >= COND_WARN_FRACTION * cond_halt)
        cond_text = "n/a" if cond is None else f"{cond:.1f}"
        text = f"state: {state} | cond(D) {cond_text} / {cond_halt:g}"
        if near:
            text = "NEAR HALT THRESHOLD | " + text
        if halt_reason:
            text += f" | halt: {halt_reason}"
        self._set("status_label", "text", text)
        self._set("status_html", "content", self._status_html(state, cond, cond_halt, warnings, halt_reason))
        self._status = {"state": state, "cond": cond, "cond_halt": cond_halt, "near_threshold": near,
                        "colour": _STATUS_WARN_COLOUR if near else _STATUS_OK_COLOUR,
                        "halt_reason": halt_reason, "warnings": warnings, "text": text}

    # ------------------------------------------------------------------ introspection

    def timing(self) -> dict:
        """Update statistics: frames taken (of which unchanged, not redrawn), redraw time p50/p99
        (ms), achieved rate of frames taken (Hz)."""
        with self._lock:
            durations = np.array(self._update_s) * 1e3
            stamps = np.array(self._update_t)
        rate = float((len(stamps) - 1) / (stamps[-1] - stamps[0])) if len(stamps) > 1 and stamps[-1] > stamps[0] else 0.0
        return {
            "frames": self._frames,
            "unchanged_frames": self._skipped,
            "update_ms_p50": float(np.percentile(durations, 50)) if len(durations) else None,
            "update_ms_p99": float(np.percentile(durations, 99)) if len(durations) else None,
            "rate_hz": rate,
            "target_rate_hz": self._rate_hz,
            "errors": self._snapshot_errors,
        }

    def scene_summary(self) -> dict:
        """The scene as the viser handles hold it (scene units m; lengths also in cm).

        Keys: nodes (all scene node names), units, scale, platform, ghost, links, arrows,
        base_joints, platform_joints, payload, status, gui, timing.
        """
        with self._lock:
            server = self.server
            h = self._h
            s = SCENE_M_PER_CM
            nodes = sorted(name for name, handle in server.scene._handle_from_node_name.items()
                           if not handle._impl.removed)
            plat_pos = np.array(h["platform"].position, dtype=float)
            plat_wxyz = np.array(h["platform"].wxyz, dtype=float)
            R = vtf.SO3(plat_wxyz).as_matrix()
            links, arrows = [], []
            link_positions = np.array(h["links"].batched_positions, dtype=float)
            link_wxyzs = np.array(h["links"].batched_wxyzs, dtype=float)
            link_scales = np.array(h["links"].batched_scales, dtype=float).reshape(6, 3)
            link_colours = np.array(h["links"].batched_colors).reshape(6, 3)
            for i in range(6):
                axis = vtf.SO3(link_wxyzs[i]).as_matrix()[:, 2]
                half = 0.5 * link_scales[i, 2] * axis
                links.append({
                    "link": i + 1, "name": f"{h['links'].name}[{i}]",
                    "start_m": (link_positions[i] - half).tolist(),
                    "end_m": (link_positions[i] + half).tolist(), "length_cm": float(link_scales[i, 2]) / s,
                    "radius_m": float(link_scales[i, 0]), "color": tuple(int(x) for x in link_colours[i]),
                    "margin_fraction": float(self._fractions[i]),
                })
                a = h["arrows"][i]
                pts = np.array(a.points, dtype=float)[0]
                colour = tuple(int(x) for x in np.array(a.colors).reshape(-1, 3)[0])
                label = h["force_labels"][i]
                arrows.append({
                    "link": i + 1, "name": a.name, "visible": bool(a.visible),
                    "start_m": pts[0].tolist(), "end_m": pts[1].tolist(),
                    "length_cm": float(np.linalg.norm(pts[1] - pts[0])) / s if a.visible else 0.0,
                    "direction": ((pts[1] - pts[0]) / max(np.linalg.norm(pts[1] - pts[0]), 1e-12)).tolist(),
                    "head_length_m": float(a.head_length),
                    "color": colour,
                    "kind": ("compression" if colour == COMPRESSION_RGB else "tension") if a.visible else None,
                    "force_kgf": float(self._forces[i]),
                    "label": label.text, "label_name": label.name,
                })
            payload = []
            for sphere, label, w in self._payload_nodes:
                local = np.array(sphere.position, dtype=float)
                payload.append({"name": sphere.name, "weight_kgf": w, "radius_m": float(sphere.radius),
                                "local_m": local.tolist(), "world_m": (plat_pos + R @ local).tolist(),
                                "label": label.text})
            pose = None
            if self._pose is not None:
                pose = dict(zip(_POSE_KEYS, [*self._pose[:3], *np.degrees(self._pose[3:])]))
            ghost = h["ghost"]
            return {
                "url": self.url, "port": self.port,
                "nodes": nodes,
                "units": "m", "scene_m_per_cm": s, "arrow_cm_per_kgf": ARROW_CM_PER_KGF,
                "colours": {"compression": COMPRESSION_RGB, "tension": TENSION_RGB,
                            "margin_green": MARGIN_GREEN_RGB, "margin_amber": MARGIN_AMBER_RGB,
                            "margin_red": MARGIN_RED_RGB},
                "base": {"name": h["base_plate"].name, "vertices_m": np.array(h["base_plate"].vertices).tolist()},
                "platform": {"name": h["platform"].name, "plate": h["platform_plate"].name,
                             "position_m": plat_pos.tolist(), "wxyz": plat_wxyz.tolist(), "pose": pose,
                             "vertices_m": np.array(h["platform_plate"].vertices).tolist()},
                "ghost": {"name": ghost.name, "visible": bool(ghost.visible),
                          "position_m": np.array(ghost.position, dtype=float).tolist(),
                          "wxyz": np.array(ghost.wxyz, dtype=float).tolist(),
                          "opacity": h["ghost_plate"].opacity},
                "links": links,
                "arrows": arrows,
                "base_joints": [{"name": sp.name, "label": lb.text,
                                 "position_m": np.array(sp.position, dtype=float).tolist()}
                                for sp, lb in h["base_joints"]],
                "platform_joints": [{"name": sp.name, "label": lb.text,
                                     "local_m": np.array(sp.position, dtype=float).tolist()}
                                    for sp, lb in h["platform_joints"]],
                "payload": payload,
                "status": {**self._status, "label": h["status_label"].text,
                           "html": h["status_html"].content},
                "gui": {"halt_button": h["halt_button"].label, "halt_presses": self._halt_presses,
                        "legend": h["legend"].content,
                        "share_button": False,
                        "share_handler": viser_messages.ShareUrlRequest in server._websock_server._incoming_handlers},
                "timing": self.timing(),
            }
