"""The 3D view's update thread: each telemetry frame applied to the scene in one atomic batch,
only the properties that changed sent, and the update statistics."""
from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from control_core.errors import PayloadError
from control_core.model.hydraulics import load_margins
from control_core.model.statics import Payload

from . import scene as sc
from .frames import _PAYLOAD_RGB, _SCENE_KEYS, _vector, pose_from_document

log = logging.getLogger("server.viewer")


class SceneUpdates:
    """Telemetry frames → the scene (a part of :class:`server.viewer.Viewer`)."""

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
        volume = self._h.get("volume")
        if volume is not None:
            volume.offer(frame)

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
