"""Test helpers for the viser 3D view: telemetry frames from the core, a headless viser client
speaking viser's wire protocol, and a probe that reads the scene back from the viser handles.

The probe reads what viser holds (the handles the view drew into), never the view's own
bookkeeping, so a test of it checks what a client would be sent.
"""
from __future__ import annotations

import threading
import time

import msgspec
import numpy as np
import viser
import viser.transforms as vtf
import zstandard
from websockets.sync.client import connect

from control_core.model import hydraulics, statics
from control_core.model.kinematics import inverse_kinematics
from server.viewer import scene as sc
CM = 1.0 / sc.SCENE_M_PER_CM
POSE_KEYS = ("x", "y", "z", "alpha", "beta", "gamma")


def pose_doc(q):
    return {"x": q[0], "y": q[1], "z": q[2], "alpha": float(np.degrees(q[3])),
            "beta": float(np.degrees(q[4])), "gamma": float(np.degrees(q[5]))}


def make_frame(cfg, geom, q, t=0.0, state="running", q_cmd=None, cond_halt=1000.0, with_margins=True):
    """A telemetry frame of docs/API.md (+ the loop's extra keys) for pose q (cm, rad), from the core."""
    payload = statics.unbalanced_payload(geom)
    model = statics.StaticsModel.build(cfg, geom, payload)
    res = statics.static_forces(model, np.asarray(q, dtype=float))
    push, pull = hydraulics.load_margins(res.f_p, cfg.actuator)
    lengths = inverse_kinematics(geom, np.asarray(q, dtype=float))
    frame = {
        "t": t, "state": state, "xi": (lengths - cfg.links.retracted_length_cm).tolist(),
        "r": (lengths - cfg.links.retracted_length_cm).tolist(), "u": [0.0] * 6, "k": [1.8] * 6,
        "f": res.f_p.tolist(), "pose": pose_doc(q), "cond": res.cond, "warnings": [],
        "loop": {"period_ms": 10.0, "jitter_ms_p99": 0.1, "overruns": 0},
        "halt_reason": None, "run_id": "r1",
        "pose_cmd": pose_doc(q if q_cmd is None else q_cmd),
        "payload": payload.to_document(), "cond_halt": cond_halt,
    }
    if with_margins:
        frame["margins"] = np.column_stack([push, pull]).tolist()
    return frame


class Latest:
    """A thread-safe 'latest frame' holder, like the loop's snapshot()."""

    def __init__(self, frame):
        self._lock = threading.Lock()
        self._frame = frame
        self.calls = 0

    def set(self, frame):
        with self._lock:
            self._frame = frame

    def __call__(self):
        with self._lock:
            self.calls += 1
            return None if self._frame is None else dict(self._frame)


# --------------------------------------------------------------------------- the probe

def _arrow(handle, label) -> dict:
    pts = np.array(handle.points, dtype=float)[0]
    colour = tuple(int(x) for x in np.array(handle.colors).reshape(-1, 3)[0])
    visible = bool(handle.visible)
    length = float(np.linalg.norm(pts[1] - pts[0])) if visible else 0.0
    return {
        "name": handle.name, "visible": visible, "start_m": pts[0].tolist(), "end_m": pts[1].tolist(),
        "length_m": length, "length_cm": length * CM,
        "direction": ((pts[1] - pts[0]) / max(np.linalg.norm(pts[1] - pts[0]), 1e-12)).tolist(),
        "head_length_m": float(handle.head_length), "color": colour,
        "kind": ("compression" if colour == sc.COMPRESSION_RGB else "tension") if visible else None,
        "label": label.text, "label_name": label.name,
        "label_m": np.array(label.position, dtype=float).tolist(),
    }


def _links(h) -> list[dict]:
    positions = np.array(h["links"].batched_positions, dtype=float)
    wxyzs = np.array(h["links"].batched_wxyzs, dtype=float)
    scales = np.array(h["links"].batched_scales, dtype=float).reshape(6, 3)
    colours = np.array(h["links"].batched_colors).reshape(6, 3)
    out = []
    for i in range(6):
        half = 0.5 * scales[i, 2] * vtf.SO3(wxyzs[i]).as_matrix()[:, 2]
        out.append({"link": i + 1, "start_m": (positions[i] - half).tolist(),
                    "end_m": (positions[i] + half).tolist(), "length_cm": float(scales[i, 2]) * CM,
                    "radius_m": float(scales[i, 0]), "color": tuple(int(x) for x in colours[i])})
    return out


def scene_summary(view) -> dict:
    """The scene as the viser handles hold it (scene units m; lengths also in cm)."""
    h = view.handles
    server = view.server
    nodes = sorted(name for name, handle in server.scene._handle_from_node_name.items()
                   if not handle._impl.removed)
    plat_pos = np.array(h["platform"].position, dtype=float)
    plat_wxyz = np.array(h["platform"].wxyz, dtype=float)
    R = vtf.SO3(plat_wxyz).as_matrix()
    payload = []
    for sphere, label, w in h.get("payload", []):
        local = np.array(sphere.position, dtype=float)
        payload.append({"name": sphere.name, "weight_kgf": w, "radius_m": float(sphere.radius),
                        "local_m": local.tolist(), "world_m": (plat_pos + R @ local).tolist(),
                        "label": label.text})
    ghost = h["ghost"]
    status_text = h["status_label"].text
    return {
        "nodes": nodes,
        "base": {"vertices_m": np.array(h["base_plate"].vertices).tolist()},
        "platform": {"position_m": plat_pos.tolist(), "wxyz": plat_wxyz.tolist(),
                     "vertices_m": np.array(h["platform_plate"].vertices).tolist(),
                     "color": tuple(int(c) for c in h["platform_plate"].color)},
        "ghost": {"visible": bool(ghost.visible), "position_m": np.array(ghost.position, dtype=float).tolist(),
                  "wxyz": np.array(ghost.wxyz, dtype=float).tolist(), "opacity": h["ghost_plate"].opacity},
        "links": _links(h),
        "arrows": [_arrow(a, lb) for a, lb in zip(h["arrows"], h["force_labels"])],
        "base_joints": [{"label": lb.text, "position_m": np.array(sp.position, dtype=float).tolist()}
                        for sp, lb in h["base_joints"]],
        "platform_joints": [{"label": lb.text, "local_m": np.array(sp.position, dtype=float).tolist()}
                            for sp, lb in h["platform_joints"]],
        "payload": payload,
        "status": {"label": status_text, "near_threshold": status_text.startswith("NEAR HALT THRESHOLD"),
                   "html": h["status_html"].content, "state_html": h["state_html"].content},
        "gui": {"halt_button": h["halt_button"].label, "legend": h["legend"].content},
        "timing": view.timing(),
    }


# --------------------------------------------------------------------------- headless client

def decode_frame(data: bytes) -> list[dict]:
    """viser's wire format: [u64 raw size][u64 zstd size][zstd msgpack][8-aligned binary buffers]."""
    raw_size = int.from_bytes(data[0:8], "little")
    comp_size = int.from_bytes(data[8:16], "little")
    inner = msgspec.msgpack.decode(
        zstandard.ZstdDecompressor().decompress(data[16:16 + comp_size], max_output_size=raw_size))
    offset = 16 + comp_size
    buffers = []
    for n in inner["binaryBufferLengths"]:
        offset += (8 - offset % 8) % 8
        buffers.append(data[offset:offset + n])
        offset += n

    def fill(obj):
        if isinstance(obj, dict):
            if "__binary_index" in obj and "dtype" in obj:
                return np.frombuffer(buffers[obj["__binary_index"]], dtype=np.dtype(obj["dtype"]))
            return {k: fill(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [fill(v) for v in obj]
        return obj

    return [fill(m) for m in inner["messages"]]


class SceneState:
    """The scene and GUI as a viser client would hold them, rebuilt from messages (dicts)."""

    def __init__(self):
        self.nodes: dict[str, dict] = {}
        self.gui: dict[str, dict] = {}
        self.theme: dict | None = None
        self.kinds: list[str] = []

    def apply(self, m: dict) -> None:
        kind = m["type"]
        self.kinds.append(kind)
        if kind == "ThemeConfigurationMessage":
            self.theme = m
        elif kind == "RemoveSceneNodeMessage":
            self.nodes.pop(m["name"], None)
        elif kind == "SetPositionMessage" and m["name"] in self.nodes:
            self.nodes[m["name"]]["position"] = np.asarray(m["position"], dtype=float)
        elif kind == "SetOrientationMessage" and m["name"] in self.nodes:
            self.nodes[m["name"]]["wxyz"] = np.asarray(m["wxyz"], dtype=float)
        elif kind == "SetSceneNodeVisibilityMessage" and m["name"] in self.nodes:
            self.nodes[m["name"]]["visible"] = m["visible"]
        elif kind == "SceneNodeUpdateMessage" and m["name"] in self.nodes:
            self.nodes[m["name"]]["props"].update(m["updates"])
        elif kind == "GuiUpdateMessage" and m["uuid"] in self.gui:
            self.gui[m["uuid"]]["props"].update(m["updates"])
        elif kind.startswith("Gui") and "uuid" in m and isinstance(m.get("props"), dict):
            self.gui[m["uuid"]] = {"type": kind, "props": dict(m["props"])}
        elif "name" in m and isinstance(m.get("props"), dict):
            self.nodes[m["name"]] = {"type": kind, "props": dict(m["props"]),
                                     "position": np.zeros(3), "wxyz": np.array([1.0, 0, 0, 0]),
                                     "visible": True}

    def button(self, label: str) -> str:
        return next(u for u, g in self.gui.items()
                    if g["type"] == "GuiButtonMessage" and g["props"]["label"] == label)


def _as_dict(message) -> dict:
    out = {"type": type(message).__name__}
    for k, v in vars(message).items():
        out[k] = dict(vars(v)) if hasattr(v, "__dataclass_fields__") else v
    return out


def buffer_state(view) -> SceneState:
    """viser's Python-side scene state: its persistent broadcast buffer, replayed in order."""
    buf = view.server._websock_server._broadcast_buffer
    with buf.buffer_lock:
        messages = [buf.message_from_id[k] for k in sorted(buf.message_from_id)]
    state = SceneState()
    for m in messages:
        state.apply(_as_dict(m))
    return state


def camera_message() -> bytes:
    return msgspec.msgpack.encode({
        "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [3.0, -3.0, 2.0],
        "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640,
        "look_at": [0.0, 0.0, 0.5], "up_direction": [0.0, 0.0, 1.0]})


def arrow_length_cm(node) -> float:
    pts = np.asarray(node["props"]["points"], dtype=float).reshape(-1, 2, 3)[0]
    return float(np.linalg.norm(pts[1] - pts[0])) * CM


def open_client(port: int, origin: str | None = None, **kwargs):
    """A viser websocket client on 127.0.0.1:port, with the browser's Origin header if given."""
    headers = {} if origin is None else {"Origin": origin}
    return connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                   open_timeout=5, max_size=None, additional_headers=headers, **kwargs)


def drain_until(ws, state: SceneState, done, timeout_s: float = 10.0) -> bool:
    """Receive and apply messages until done() or the timeout; done()'s last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not done():
        try:
            data = ws.recv(timeout=0.2)
        except TimeoutError:
            continue
        for m in decode_frame(data):
            state.apply(m)
    return done()
