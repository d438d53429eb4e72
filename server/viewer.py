"""The viser 3D view of the platform: a live scene drawn from the loop's telemetry, and a HALT.

What the scene shows, its units and colours: :mod:`server.scene` (pure geometry). How the view
is protected from its clients (viser has no authentication): :mod:`server.viser_compat`. In
short, the view binds loopback unless told otherwise, a browser page from a foreign origin
cannot open its websocket, and a client can do exactly one thing: press HALT.

Layout, for a view embedded in the dashboard: a small floating panel in the top-right corner
holds HALT and the console state (coloured by :func:`server.scene.state_style`); viser's own
control panel, with cond(D), the halt reason, the warnings and the legend, starts minimised;
the camera is fitted to the platform's whole workspace.

The update thread never runs inside the control cycle: it only calls ``snapshot()``, which
returns a copy of the loop's latest frame, and a HALT press reaches ``halt()`` through a thread
of its own, so neither a slow halt nor a slow scene holds up the other.
"""
from __future__ import annotations

import html
import ipaddress
import logging
import math
import socket
import threading
import time
from collections import deque
from types import MappingProxyType
from typing import Any, Callable, Iterable, Mapping

import numpy as np
import viser

from control_core.config import Config
from control_core.errors import PayloadError
from control_core.hydraulics import load_margins
from control_core.kinematics import Geometry
from control_core.statics import Payload

from . import scene as sc
from . import viewer_holder, viser_compat

log = logging.getLogger(__name__)

__all__ = ["Viewer", "HALT_REASON", "COND_WARN_FRACTION", "pose_from_document", "own_origins"]

#: cond(D) is shown in red from this fraction of cond_halt on.
COND_WARN_FRACTION = 0.8
#: The reason the HALT button passes to halt().
HALT_REASON = "operator halt (3D view)"

_BASE_RGB = (110, 110, 120)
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
_LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")


# --------------------------------------------------------------------------- frame reading

def pose_from_document(doc: Any) -> np.ndarray | None:
    """docs/API.md Pose {"x","y","z" cm, "alpha","beta","gamma" deg} → (6,) cm/rad, or None when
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


def own_origins(host: str, port: int) -> list[str]:
    """The origins a browser shows for a view served on host:port: the loopback names, the bind
    address itself, and on a wildcard bind the machine's host names."""
    names = set(_LOOPBACK_NAMES)
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        names.add(host)
    else:
        if address.is_unspecified:
            names.update({socket.gethostname(), socket.getfqdn()})
        else:
            names.add(f"[{host}]" if address.version == 6 else host)
    return sorted(f"http://{name}:{port}" for name in names if name)


# --------------------------------------------------------------------------- the view

class Viewer:
    """The viser 3D view, updated from telemetry frames at ``rate_hz`` in its own thread.

    Parameters
    ----------
    cfg : the platform config (geometry, actuator capacities, default cond_halt).
    snapshot : returns the latest telemetry frame (docs/API.md websocket frame plus "run_id",
        "halt_reason", "margins", "pose_cmd", "payload", "cond_halt"); must be cheap and never
        block on the control cycle.
    halt : called with HALT_REASON when the operator presses HALT in the view.
    host, port : where viser listens (loopback by default); viser moves to the next free port
        when ``port`` is busy (``port=0``: any free port) — read :attr:`port`.
    rate_hz : update rate of the scene, Hz.
    allowed_origins : browser origins besides the view's own (:func:`own_origins`) allowed to
        open its websocket, e.g. the console's ``http://127.0.0.1:8000``.
    """

    def __init__(self, cfg: Config, snapshot: Callable[[], dict], halt: Callable[[str], None],
                 host: str = "127.0.0.1", port: int = 8080, rate_hz: float = 30.0,
                 allowed_origins: Iterable[str] = ()):
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and 0 < rate_hz <= 240):
            raise ValueError(f"viewer rate_hz must be in (0, 240] Hz, got {rate_hz!r}")
        self._allowed_origins = tuple(allowed_origins)
        for origin in self._allowed_origins:
            if viser_compat.normalise_origin(origin) is None:
                raise ValueError(f"allowed origin {origin!r} is not scheme://host[:port] (http or https)")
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
        self._firewall: viser_compat.ClientFirewall | None = None
        self._thread: threading.Thread | None = None
        self._halt_thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._halt_pressed = threading.Event()
        self._lock = threading.RLock()
        self._h: dict[str, Any] = {}
        self._payload_key: tuple | None = None
        self._pose: np.ndarray | None = None
        self._fractions = np.full(6, np.nan)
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
        self._halts_called = 0
        self._first_press_t: float | None = None
        self._halt_latency_s: deque[float] = deque(maxlen=1000)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "Viewer":
        """Check viser, start it on host:port behind its guards, build the scene, start the
        update and halt threads. Raises ViserCompatibilityError on an unsupported viser."""
        with self._lock:
            if self._server is not None:
                return self
            viser_compat.check_viser()
            viser_compat.install_origin_guard()
            server = viser.ViserServer(host=self._host, port=self._requested_port,
                                       label="Stewart platform", verbose=False)
            try:
                port = server.get_port()
                allowed = viser_compat.allow_origins(port, [*own_origins(self._host, port),
                                                            *self._allowed_origins])
                self._firewall = viser_compat.ClientFirewall(server, allowed)
                self._server = server
                viser_compat.disable_sharing(server)
                self._build_scene(server)
                self._build_gui(server)
            except Exception:
                viser_compat.forget_origins(server.get_port())
                server.stop()
                self._server = None
                self._firewall = None
                raise
        self._stop.clear()
        self._halt_thread = threading.Thread(target=self._halt_worker, name="viser-view-halt", daemon=True)
        self._halt_thread.start()
        self._thread = threading.Thread(target=self._run, name="viser-view-update", daemon=True)
        self._thread.start()
        log.info("3D view (viser) on %s", self.url)
        return self

    def stop(self) -> None:
        """Stop the threads (bounded joins) and the viser server. Idempotent."""
        self._stop.set()
        self._halt_pressed.set()
        for thread in (self._thread, self._halt_thread):
            if thread is not None:
                thread.join(timeout=5.0)
        self._thread = self._halt_thread = None
        with self._lock:
            server, self._server = self._server, None
            if server is not None:
                viser_compat.forget_origins(server.get_port())
                server.stop()

    @property
    def port(self) -> int:
        """The port viser really listens on (it moves on when the requested one is busy)."""
        if self._server is None:
            raise RuntimeError("the 3D view is not started")
        return self._server.get_port()

    @property
    def url(self) -> str:
        host = f"[{self._host}]" if ":" in self._host else self._host
        return f"http://{host}:{self.port}"

    @property
    def server(self) -> viser.ViserServer:
        """The underlying ViserServer (for tests and embedding)."""
        if self._server is None:
            raise RuntimeError("the 3D view is not started")
        return self._server

    @property
    def handles(self) -> Mapping[str, Any]:
        """The scene and GUI handles by name, read-only (for tests and embedding)."""
        return MappingProxyType(self._h)

    @property
    def firewall(self) -> viser_compat.ClientFirewall:
        """The client firewall: counts of dropped messages and presses (for tests)."""
        if self._firewall is None:
            raise RuntimeError("the 3D view is not started")
        return self._firewall

    # ------------------------------------------------------------------ scene construction

    @staticmethod
    def _add_joints(scene, parent: str, letter: str, points: np.ndarray, lift_m: float) -> list:
        """Joints `letter`1-6 (numbered as in the paper) as spheres with labels, under `parent`;
        points (6, 3) cm in the parent's frame."""
        labels = sc.joint_label_positions(points, lift_m)
        joints = []
        for i in range(6):
            name = f"{letter}{i + 1}"
            sphere = scene.add_icosphere(f"{parent}/joints/{name}", radius=sc.JOINT_RADIUS_M,
                                         color=_JOINT_RGB, position=points[i] * sc.SCENE_M_PER_CM)
            label = scene.add_label(f"{parent}/joint_labels/{name}", name, position=labels[i],
                                    anchor="center-center")
            joints.append((sphere, label))
        return joints

    def _build_scene(self, server: viser.ViserServer) -> None:
        s = sc.SCENE_M_PER_CM
        g = self._geom
        links = self._cfg.links
        scene = server.scene
        h = self._h
        # The status label floats above the highest level pose; the camera keeps it in view too.
        top = sc.platform_height_range(g, links.min_length_cm, links.max_length_cm)[1] * s + 0.25
        points = np.vstack([sc.scene_points(g, links.min_length_cm, links.max_length_cm), [[0.0, 0.0, top]]])
        fit = sc.fit_camera(points)
        server.initial_camera.fov = fit.fov_rad
        server.initial_camera.position = fit.position
        server.initial_camera.look_at = fit.look_at
        scene.set_up_direction("+z")
        h["camera"] = fit

        h["base"] = scene.add_frame("/base", show_axes=True, axes_length=0.25, axes_radius=0.006)
        v, f = sc.plate_mesh(g.B, -sc.BASE_THICKNESS_M, 0.0)
        h["base_plate"] = scene.add_mesh_simple("/base/plate", v, f, color=_BASE_RGB,
                                                side="double", flat_shading=True)
        h["base_ring"] = scene.add_line_segments("/base/ring", sc.ring_segments(g.base_radius, 0.0),
                                                 _BASE_RGB, thickness=0.004)
        h["base_joints"] = self._add_joints(scene, "/base", "B", g.B, lift_m=0.0)

        q0 = np.array([0.0, 0.0, 0.5 * (links.min_length_cm + links.max_length_cm), 0.0, 0.0, 0.0])
        idle = sc.state_style("idle")
        h["platform"] = scene.add_frame("/platform", show_axes=True, axes_length=0.2,
                                        axes_radius=0.005, position=q0[:3] * s)
        v, f = sc.plate_mesh(g.P, 0.0, sc.PLATFORM_THICKNESS_M)
        h["platform_plate"] = scene.add_mesh_simple("/platform/plate", v, f, color=idle.platform_rgb,
                                                    side="double", flat_shading=True)
        h["platform_ring"] = scene.add_line_segments(
            "/platform/ring", sc.ring_segments(g.platform_radius, sc.PLATFORM_THICKNESS_M),
            _BASE_RGB, thickness=0.004)
        h["platform_joints"] = self._add_joints(scene, "/platform", "P", g.P, lift_m=0.04)

        h["ghost"] = scene.add_frame("/ghost", show_axes=False, visible=False, position=q0[:3] * s)
        h["ghost_plate"] = scene.add_mesh_simple("/ghost/plate", v, f, color=_GHOST_RGB,
                                                 opacity=_GHOST_OPACITY, side="double",
                                                 cast_shadow=False, receive_shadow=False)

        self._build_links(scene, sc.platform_joints_in_base(g, q0))
        h["status_label"] = scene.add_label("/status", "state: (no telemetry yet)",
                                            position=(0.0, 0.0, top), anchor="bottom-center",
                                            font_screen_scale=1.2)

    def _build_links(self, scene, p_world: np.ndarray) -> None:
        """The links, their force arrows and labels, at the platform joints p_world (6, 3) cm."""
        g = self._geom
        h = self._h
        # The six links are one batched mesh of six cylinder instances: one message per frame
        # for their poses instead of eighteen.
        cv, cf = sc.unit_cylinder_mesh()
        positions, wxyzs, scales = sc.link_instances(g.B, p_world)
        h["links"] = scene.add_batched_meshes_simple(
            "/links", cv, cf, batched_wxyzs=wxyzs, batched_positions=positions,
            batched_scales=scales, batched_colors=np.tile(sc.MARGIN_GREEN_RGB, (6, 1)).astype(np.uint8),
            lod="off", flat_shading=False)
        scene.add_frame("/forces", show_axes=False)
        scene.add_frame("/force_labels", show_axes=False)
        h["arrows"], h["force_labels"] = [], []
        labels = sc.force_label_positions(g.B, p_world)
        for i in range(6):
            h["arrows"].append(scene.add_arrows(
                f"/forces/f{i + 1}", np.zeros((1, 2, 3)), np.array([sc.COMPRESSION_RGB], dtype=np.uint8),
                shaft_radius=sc.ARROW_SHAFT_RADIUS_M, head_radius=sc.ARROW_HEAD_RADIUS_M,
                head_length=0.0, visible=False))
            h["force_labels"].append(scene.add_label(
                f"/force_labels/f{i + 1}", sc.force_label(i + 1, math.nan), anchor="center-left",
                position=labels[i]))

    def _build_gui(self, server: viser.ViserServer) -> None:
        gui = server.gui
        h = self._h
        # HALT and the state word in a small panel of their own that stays open in a corner;
        # the details live in viser's control panel, minimised so it covers nothing.
        h["halt_panel"] = panel = gui.add_panel()
        with panel.add_tab("Console"):
            h["halt_button"] = gui.add_button("HALT", color="red", icon=viser.Icon.HAND_STOP,
                                              hint="Emergency halt: valves to zero, latched")
            h["state_html"] = gui.add_html(self._state_html("(no telemetry yet)", None, None))
            h["holder_text"] = viewer_holder.attach(gui, self._snapshot, lambda: self._server is not server).handle
        panel.float(x=-8, y=8, width=240)
        self.firewall.guard_button(h["halt_button"], self._on_halt_press)
        h["status_html"] = gui.add_html(self._status_html(None, None, [], None))
        h["legend"] = gui.add_markdown(
            f"**Scene in metres.** **Force arrows**: {sc.ARROW_M_PER_KGF:g} m per kgf of |f_P_ix| "
            f"({100 * sc.ARROW_M_PER_KGF:.2f} m per 100 kgf), at least {sc.ARROW_MIN_M:g} m long; "
            f"blue = compression (f < 0), red = tension; each labelled in kgf at its link's "
            f"midpoint. **Links**: load margin min(push, pull) / capacity, green "
            f">= {sc.MARGIN_GREEN_FRACTION:.0%}, amber {sc.MARGIN_AMBER_FRACTION:.0%}, red 0 %. "
            f"**Ghost**: commanded pose. **Platform colour**: the console state.")
        gui.main_panel.minimize()

    def _on_halt_press(self, _client_id: int) -> None:
        """A HALT press from a client (on viser's event loop): hand it to the halt thread."""
        self._halt_presses += 1
        if self._first_press_t is None:
            self._first_press_t = time.perf_counter()
        self._halt_pressed.set()

    def _halt_worker(self) -> None:
        """Calls halt() once per burst of presses, off viser's event loop."""
        while True:
            self._halt_pressed.wait()
            if self._stop.is_set():
                return
            self._halt_pressed.clear()
            pressed_t, self._first_press_t = self._first_press_t, None
            try:
                self._halt(HALT_REASON)
                self._halts_called += 1
            except Exception:
                log.exception("halt() from the 3D view failed")
            if pressed_t is not None:
                self._halt_latency_s.append(time.perf_counter() - pressed_t)
            log.warning("HALT pressed in the 3D view")

    # ------------------------------------------------------------------ updates

    def _run(self) -> None:
        period = 1.0 / self._rate_hz
        deadline = time.perf_counter()
        while not self._stop.is_set():
            try:
                self.firewall.reassert()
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
        s = sc.SCENE_M_PER_CM
        q = pose_from_document(frame.get("pose"))
        if q is not None:
            self._pose = q
        q = self._pose
        if q is not None:
            self._set("platform", "position", q[:3] * s)
            self._set("platform", "wxyz", sc.wxyz_from_angles(*q[3:]))

        q_cmd = pose_from_document(frame.get("pose_cmd"))
        if q_cmd is not None:
            self._set("ghost", "position", q_cmd[:3] * s)
            self._set("ghost", "wxyz", sc.wxyz_from_angles(*q_cmd[3:]))
        self._set("ghost", "visible", q_cmd is not None)

        f = _vector(frame, "f", (6,))
        f = np.full(6, np.nan) if f is None else f
        margins = _vector(frame, "margins", (6, 2))
        if margins is not None:
            push, pull = margins[:, 0], margins[:, 1]
        else:
            push, pull = load_margins(f, self._cfg.actuator)
        self._fractions = sc.margin_fraction(push, pull, self._push_capacity, self._pull_capacity)

        if q is not None:
            self._update_links(self._geom.B, sc.platform_joints_in_base(self._geom, q), f)
        else:
            for i in range(6):
                self._set(("force_labels", i), "text", sc.force_label(i + 1, float(f[i])))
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
        positions, wxyzs, scales = sc.link_instances(b, p)
        self._set("links", "batched_positions", positions.astype(np.float32))
        self._set("links", "batched_wxyzs", wxyzs.astype(np.float32))
        self._set("links", "batched_scales", scales.astype(np.float32))
        self._set("links", "batched_colors",
                  np.array([sc.margin_colour(float(x)) for x in self._fractions], dtype=np.uint8))

        points, lengths, label_positions = sc.arrow_geometry(b, p, f)
        for i in range(6):
            shown = bool(lengths[i] > 0.0)
            if shown:
                self._set(("arrows", i), "points", points[i:i + 1].astype(np.float32))
                self._set(("arrows", i), "colors",
                          np.array([sc.COMPRESSION_RGB if f[i] < 0 else sc.TENSION_RGB], dtype=np.uint8))
                # The head is part of the arrow's length: a short arrow gets a short head.
                self._set(("arrows", i), "head_length", float(min(sc.ARROW_HEAD_LENGTH_M, 0.5 * lengths[i])))
            self._set(("arrows", i), "visible", shown)
            self._set(("force_labels", i), "position", label_positions[i])
            self._set(("force_labels", i), "text", sc.force_label(i + 1, float(f[i])))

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
        for sphere, label, _w in self._h.get("payload", []):
            sphere.remove()
            label.remove()
        nodes = []
        scene = self.server.scene
        for k, m in enumerate(payload.masses):
            radius, centre = sc.payload_sphere(m.weight_kgf, m.position_cm)
            sphere = scene.add_icosphere(f"/platform/payload/m{k + 1}", radius=radius,
                                         color=_PAYLOAD_RGB, position=centre)
            label = scene.add_label(f"/platform/payload_labels/m{k + 1}", f"{m.weight_kgf:g} kgf",
                                    position=centre + np.array([0.0, 0.0, radius + 0.02]),
                                    anchor="bottom-center")
            nodes.append((sphere, label, m.weight_kgf))
        self._h["payload"] = nodes

    @staticmethod
    def _state_html(state: str, cond: float | None, cond_halt: float | None) -> str:
        style = sc.state_style(state)
        near = cond is not None and cond_halt is not None and (
            not math.isfinite(cond) or cond >= COND_WARN_FRACTION * cond_halt)
        cond_colour = _STATUS_WARN_COLOUR if near else "inherit"
        cond_text = "n/a" if cond is None else f"{cond:.1f}"
        halt_text = "" if cond_halt is None else f" / {cond_halt:g}"
        return (f'<div style="font-family: sans-serif; line-height: 1.3; white-space: normal">'
                f'<div style="color: {style.text_hex}; font-size: 16px"><b>{html.escape(state.upper())}</b></div>'
                f'<div style="color: {style.text_hex}; font-size: 13px">{html.escape(style.words)}</div>'
                f'<div style="font-size: 13px; color: {cond_colour}">cond(D) {cond_text}{halt_text}</div>'
                f'</div>')

    @staticmethod
    def _status_html(cond: float | None, cond_halt: float | None, warnings: list[str],
                     halt_reason: str | None) -> str:
        near = cond is not None and cond_halt is not None and (
            not math.isfinite(cond) or cond >= COND_WARN_FRACTION * cond_halt)
        colour = _STATUS_WARN_COLOUR if near else _STATUS_OK_COLOUR
        cond_text = "n/a" if cond is None else f"{cond:.1f}"
        halt_text = "n/a" if cond_halt is None else f"{cond_halt:g}"
        parts = [
            '<div style="font-family: sans-serif; line-height: 1.5">',
            f'<div>cond(D): <b style="color: {colour}">{cond_text}</b> (halt at {halt_text})</div>',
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
        style = sc.state_style(state)
        self._set("platform_plate", "color", style.platform_rgb)
        self._set("status_label", "text", text)
        self._set("state_html", "content", self._state_html(state, cond, cond_halt))
        self._set("status_html", "content", self._status_html(cond, cond_halt, warnings, halt_reason))

    # ------------------------------------------------------------------ figures

    def timing(self) -> dict:
        """Update statistics: frames taken (of which unchanged, not redrawn), redraw time p50/p99
        (ms), achieved rate of frames taken (Hz), HALT presses, halt() calls and the time from a
        press reaching the view to halt() returning (ms, median and largest)."""
        with self._lock:
            durations = np.array(self._update_s) * 1e3
            stamps = np.array(self._update_t)
        halt_ms = np.array(self._halt_latency_s) * 1e3
        rate = float((len(stamps) - 1) / (stamps[-1] - stamps[0])) if len(stamps) > 1 and stamps[-1] > stamps[0] else 0.0
        return {
            "frames": self._frames,
            "unchanged_frames": self._skipped,
            "update_ms_p50": float(np.percentile(durations, 50)) if len(durations) else None,
            "update_ms_p99": float(np.percentile(durations, 99)) if len(durations) else None,
            "rate_hz": rate,
            "target_rate_hz": self._rate_hz,
            "errors": self._snapshot_errors,
            "halt_presses": self._halt_presses,
            "halts_called": self._halts_called,
            "halt_ms_p50": float(np.median(halt_ms)) if len(halt_ms) else None,
            "halt_ms_max": float(np.max(halt_ms)) if len(halt_ms) else None,
        }
