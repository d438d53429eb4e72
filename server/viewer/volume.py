"""The reachable volume in the 3D view: a translucent surface around the neutral position, the
boundary of the positions the platform can take at its current orientation with the payload in
force (stroke, cond(D) below the halt threshold, load margins above zero:
:func:`control_core.safety.reach.reach_shell`), toggled by a checkbox beside HALT.

It is computed in a thread of its own, never in the loop nor in the view's update thread: the
update thread only hands over what the surface depends on (:meth:`ReachVolume.offer`, a few
comparisons); the thread recomputes when that changed (the payload, the threshold, the
orientation by more than :data:`ANGLE_STEP_DEG`), at most once per :data:`MIN_INTERVAL_S`.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Callable

import numpy as np

from control_core.config import Config
from control_core.errors import PayloadError
from control_core.model.geometry import Geometry
from control_core.model.statics import Payload
from control_core.safety.reach import reach_shell

from . import scene as sc
from .frames import pose_from_document

log = logging.getLogger("server.viewer")

#: The orientation is followed in steps of this many degrees (a smaller turn keeps the surface).
ANGLE_STEP_DEG = 1.0
#: Shortest time between two computations, s (the platform turning keeps it busy at most 1 in 4).
MIN_INTERVAL_S = 1.0
#: Search radius around the centre, in link strokes (the workspace map's xy span is 1.2).
SEARCH_STROKES = 1.5
#: Sphere-grid subdivisions: 642 directions, 1280 triangles.
SUBDIVISIONS = 3
VOLUME_RGB = (40, 130, 220)
VOLUME_OPACITY = 0.22
LABEL = "Reachable volume"


def _key(frame: dict, cond_halt_default: float) -> tuple | None:
    """What the surface depends on: (payload document repr, orientation in ANGLE_STEP_DEG steps,
    cond_halt); None without a pose."""
    q = pose_from_document(frame.get("pose"))
    if q is None:
        return None
    steps = tuple(int(round(math.degrees(a) / ANGLE_STEP_DEG)) for a in q[3:])
    cond_halt = frame.get("cond_halt")
    if isinstance(cond_halt, bool) or not isinstance(cond_halt, (int, float)) or not cond_halt > 0:
        cond_halt = cond_halt_default
    return repr(frame.get("payload")), steps, float(cond_halt), frame.get("payload")


class ReachVolume:
    """The checkbox, its note, the surface node and the thread that computes it."""

    def __init__(self, server: Any, cfg: Config, geom: Geometry, guard_toggle: Callable,
                 stopped: Callable[[], bool]):
        self._server = server
        self._cfg = cfg
        self._geom = geom
        self._stopped = stopped
        self._wake = threading.Event()
        self._lock = threading.Lock()
        self._shown = False
        self._wanted: tuple | None = None
        self._drawn: tuple | None = None
        self._last_t = -math.inf
        self.node = None
        self.shell = None
        self.computations = 0
        self.compute_s: list[float] = []
        gui = server.gui
        self.checkbox = gui.add_checkbox(
            LABEL, initial_value=False,
            hint="the boundary of the positions the platform can reach at its current orientation with "
                 "the payload in force (stroke, cond(D) below the halt threshold, load margins above zero)")
        self.note = gui.add_markdown("")
        self.note.visible = False
        guard_toggle(self.checkbox, self.show)
        self._thread = threading.Thread(target=self._run, name="viser-view-volume", daemon=True)
        self._thread.start()

    # --- from the other threads ---

    def show(self, shown: bool) -> None:
        """Show or hide the surface (the checkbox's value; any thread, never blocks)."""
        with self._lock:
            self._shown = bool(shown)
        if self.checkbox.value != shown:
            self.checkbox.value = shown
        self._wake.set()

    def offer(self, frame: dict) -> None:
        """What a frame the view applies says the surface depends on (the update thread; cheap)."""
        key = _key(frame, float(self._cfg.safety.cond_halt))
        if key is None:
            return
        with self._lock:
            changed = self._wanted is None or self._wanted[:3] != key[:3]
            self._wanted = key
        if changed:
            self._wake.set()

    @property
    def shown(self) -> bool:
        with self._lock:
            return self._shown

    # --- the thread ---

    def _run(self) -> None:
        while not self._stopped():
            self._wake.wait(0.5)
            self._wake.clear()
            if self._stopped():
                return
            try:
                self._step()
            except Exception:
                log.exception("3D view: the reachable volume could not be drawn")

    def _step(self) -> None:
        with self._lock:
            shown, wanted = self._shown, self._wanted
        if not shown:
            if self.node is not None:
                self.node.visible = False
            self.note.visible = False
            return
        if wanted is None:
            self._say("waiting for the platform's pose")
            return
        if wanted[:3] == (self._drawn or (None,) * 3)[:3]:
            if self.node is not None:
                self.node.visible = True
            self.note.visible = True
            return
        wait = self._last_t + MIN_INTERVAL_S - time.monotonic()
        if wait > 0:
            time.sleep(wait)
            self._wake.set()             # the wanted key may have moved on meanwhile: look again
            return
        self._compute(wanted)

    def _compute(self, wanted: tuple) -> None:
        _, steps, cond_halt, payload_doc = wanted
        try:
            payload = Payload.from_document(payload_doc) if payload_doc is not None else Payload()
        except PayloadError as exc:
            self._say(f"payload not readable: {exc}")
            self._drawn = wanted
            return
        angles = np.radians(np.array(steps, float) * ANGLE_STEP_DEG)
        links = self._cfg.links
        stroke = links.max_length_cm - links.min_length_cm
        centre = np.array(self._cfg.motion.neutral_pose[:3], float)
        t0 = time.perf_counter()
        self._last_t = time.monotonic()
        try:
            shell = reach_shell(self._cfg, self._geom, payload, centre, angles, cond_halt,
                                SEARCH_STROKES * stroke, SUBDIVISIONS)
        except ValueError as exc:
            if self.node is not None:
                self.node.visible = False
            self._say("none: the neutral position is not reachable at this orientation")
            log.info("3D view: no reachable volume: %s", exc)
            self._drawn = wanted
            return
        elapsed = time.perf_counter() - t0
        self.node = self._server.scene.add_mesh_simple(
            "/reach", (shell.vertices_cm * sc.SCENE_M_PER_CM).astype(np.float32), shell.faces,
            color=VOLUME_RGB, opacity=VOLUME_OPACITY, side="double", cast_shadow=False,
            receive_shadow=False, flat_shading=False)
        self.shell = shell
        self._drawn = wanted
        self.compute_s.append(elapsed)
        self.computations += 1
        capped = int(shell.capped.sum())
        self._say(f"{payload.weight:g} kgf, cond(D) < {cond_halt:g}: r {shell.radius_cm.min():.1f}–"
                  f"{shell.radius_cm.max():.1f} cm" + (f", {capped} rays at the search radius" if capped else "")
                  + f" ({elapsed * 1e3:.0f} ms)")

    def _say(self, text: str) -> None:
        self.note.content = f"<small>{text}</small>"
        self.note.visible = True
