"""The viser 3D view (issue 4, "3D view (viser)"): server/viewer.py.

Frames are computed from the real core (kinematics + statics with the paper's unbalanced payload)
and the scene is checked three ways: through Viewer.scene_summary() (the viser handles), through
viser's own Python-side persistent message buffer, and through a headless websocket client that
speaks viser's wire protocol on 127.0.0.1 (it also presses HALT).
"""
from __future__ import annotations

import re
import socket
import threading
import time

import msgspec
import numpy as np
import pytest
import viser
import viser.transforms as vtf
import zstandard
from websockets.sync.client import connect

from control_core import hydraulics, statics
from control_core.config import load_config
from control_core.kinematics import Geometry, inverse_kinematics, rotation_matrix
from server import viewer as viewer_module
from server.viewer import (ARROW_CM_PER_KGF, COMPRESSION_RGB, HALT_REASON, MARGIN_AMBER_RGB,
                           MARGIN_GREEN_RGB, MARGIN_RED_RGB, SCENE_M_PER_CM, TENSION_RGB, Viewer,
                           margin_colour, quaternion_z_to)

# paper, unbalanced payload (150 kgf at P_1) at [0, 0, 80, 0, 0, 0]: static link forces, kgf.
PAPER_F_Z80 = np.array([-112.45, -23.72, -67.95, -20.74, 8.13, -127.81])
CM = 1.0 / SCENE_M_PER_CM


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def geom(cfg):
    return Geometry.from_config(cfg)


def _pose_doc(q):
    return {"x": q[0], "y": q[1], "z": q[2], "alpha": float(np.degrees(q[3])),
            "beta": float(np.degrees(q[4])), "gamma": float(np.degrees(q[5]))}


def make_frame(cfg, geom, q, t=0.0, state="running", q_cmd=None, cond_halt=1000.0, with_margins=True):
    """A telemetry frame of API.md (+ the loop's extra keys) for pose q (cm, rad), from the core."""
    payload = statics.unbalanced_payload(geom)
    model = statics.StaticsModel.build(cfg, geom, payload)
    res = statics.static_forces(model, np.asarray(q, dtype=float))
    push, pull = hydraulics.load_margins(res.f_p, cfg.actuator)
    lengths = inverse_kinematics(geom, np.asarray(q, dtype=float))
    frame = {
        "t": t, "state": state, "xi": (lengths - cfg.links.retracted_length_cm).tolist(),
        "r": (lengths - cfg.links.retracted_length_cm).tolist(), "u": [0.0] * 6, "k": [1.8] * 6,
        "f": res.f_p.tolist(), "pose": _pose_doc(q), "cond": res.cond, "warnings": [],
        "loop": {"period_ms": 10.0, "jitter_ms_p99": 0.1, "overruns": 0},
        "halt_reason": None, "run_id": "r1",
        "pose_cmd": _pose_doc(q if q_cmd is None else q_cmd),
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


@pytest.fixture
def frames(cfg, geom):
    q80 = np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])
    q_tilt = np.array([3.0, -2.0, 90.0, np.radians(5.0), np.radians(-4.0), np.radians(3.0)])
    return {"z80": make_frame(cfg, geom, q80, t=1.0),
            "tilt": make_frame(cfg, geom, q_tilt, t=2.0, q_cmd=q_tilt + [1.0, 0, 0.5, 0, 0, 0]),
            "q80": q80, "q_tilt": q_tilt}


@pytest.fixture
def view(cfg, frames):
    halts: list[str] = []
    # The update thread runs from the start but finds no frame (None) until a test sets one, so
    # the synchronous update_once() calls of the other tests are not overwritten behind them.
    latest = Latest(None)
    v = Viewer(cfg, latest, halts.append, host="127.0.0.1", port=0, rate_hz=30.0)
    v.start()
    v.halts = halts
    v.latest = latest
    try:
        yield v
    finally:
        v.stop()


# --------------------------------------------------------------------------- headless client

def _decode_frame(data: bytes) -> list[dict]:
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

    def apply(self, m: dict) -> None:
        kind = m["type"]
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


def buffer_state(v: Viewer) -> SceneState:
    """viser's Python-side scene state: its persistent broadcast buffer, replayed in order."""
    buf = v.server._websock_server._broadcast_buffer
    with buf.buffer_lock:
        messages = [buf.message_from_id[k] for k in sorted(buf.message_from_id)]
    state = SceneState()
    for m in messages:
        state.apply(_as_dict(m))
    return state


def _camera_message() -> bytes:
    return msgspec.msgpack.encode({
        "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [3.0, -3.0, 2.0],
        "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640,
        "look_at": [0.0, 0.0, 0.5], "up_direction": [0.0, 0.0, 1.0]})


def _arrow_length_cm(node) -> float:
    pts = np.asarray(node["props"]["points"], dtype=float).reshape(-1, 2, 3)[0]
    return float(np.linalg.norm(pts[1] - pts[0])) * CM


# --------------------------------------------------------------------------- tests

def test_scene_holds_base_platform_six_links_and_six_arrows(view, frames):
    """closed form: the scene tree of issue 4 after a few updates."""
    for _ in range(3):
        view.update_once(frames["z80"])
    s = view.scene_summary()
    nodes = set(s["nodes"])
    for name in ["/base/plate", "/platform", "/platform/plate", "/ghost/plate", "/status", "/links"]:
        assert name in nodes
    assert len(s["links"]) == 6
    for i in range(1, 7):
        assert {f"/forces/f{i}", f"/force_labels/f{i}", f"/base/joints/B{i}",
                f"/platform/joints/P{i}", f"/base/joint_labels/B{i}", f"/platform/joint_labels/P{i}"} <= nodes
    assert [j["label"] for j in s["base_joints"]] == [f"B{i}" for i in range(1, 7)]
    assert [j["label"] for j in s["platform_joints"]] == [f"P{i}" for i in range(1, 7)]
    assert s["units"] == "m" and s["arrow_cm_per_kgf"] == ARROW_CM_PER_KGF
    # the scale is documented where the operator and the reader look
    assert f"{ARROW_CM_PER_KGF:g} cm per kgf" in viewer_module.__doc__
    assert f"{ARROW_CM_PER_KGF:g} cm per kgf" in s["gui"]["legend"]


def test_plates_at_table1_geometry(view, geom, frames):
    """paper, Table 1: plate corners are B_i (R_B = 84 cm) and P_i (R_P = 56 cm)."""
    view.update_once(frames["z80"])
    s = view.scene_summary()
    base = np.array(s["base"]["vertices_m"]) * CM
    top_ring = base[np.isclose(base[:, 2], 0.0)][:6]
    assert np.allclose(np.linalg.norm(top_ring[:, :2], axis=1), 84.0, atol=1e-3)
    for b in geom.B:
        assert np.min(np.linalg.norm(top_ring - b, axis=1)) < 1e-3
    plat = np.array(s["platform"]["vertices_m"]) * CM
    bottom_ring = plat[np.isclose(plat[:, 2], 0.0)][:6]
    assert np.allclose(np.linalg.norm(bottom_ring[:, :2], axis=1), 56.0, atol=1e-3)
    for p in geom.P:
        assert np.min(np.linalg.norm(bottom_ring - p, axis=1)) < 1e-3
    for j, b in zip(s["base_joints"], geom.B):
        assert np.allclose(np.array(j["position_m"]) * CM, b, atol=1e-6)


def test_arrow_lengths_match_paper_forces(view, frames):
    """paper, unbalanced payload at z = 80: f = [-112.45, -23.72, -67.95, -20.74, 8.13, -127.81] kgf;
    arrow length = |f| · 0.4 cm/kgf."""
    view.update_once(frames["z80"])
    arrows = view.scene_summary()["arrows"]
    lengths = np.array([a["length_cm"] for a in arrows])
    assert np.allclose(lengths, np.abs(PAPER_F_Z80) * ARROW_CM_PER_KGF, atol=0.01 * ARROW_CM_PER_KGF + 1e-4)
    forces = np.array(frames["z80"]["f"])
    assert np.allclose(lengths, np.abs(forces) * ARROW_CM_PER_KGF, rtol=1e-5, atol=1e-4)


def test_arrow_colours_and_directions_tell_compression_from_tension(view, frames, geom):
    """paper, unbalanced at z = 80: links 1-4 and 6 in compression, link 5 (+8.13 kgf) in tension."""
    view.update_once(frames["z80"])
    s = view.scene_summary()
    for a, link, f in zip(s["arrows"], s["links"], PAPER_F_Z80):
        axis = np.array(link["end_m"]) - np.array(link["start_m"])
        axis /= np.linalg.norm(axis)
        d = np.array(a["direction"])
        assert abs(abs(d @ axis) - 1.0) < 1e-5        # along the link
        if f < 0:
            assert a["color"] == COMPRESSION_RGB and a["kind"] == "compression"
            assert d @ axis < 0                      # pushes the link towards B_i
        else:
            assert a["color"] == TENSION_RGB and a["kind"] == "tension"
            assert d @ axis > 0
    assert [a["kind"] for a in s["arrows"]].count("tension") == 1


def test_labels_carry_the_kgf_values(view, frames):
    """paper, unbalanced at z = 80: the label of each arrow reads its force in kgf."""
    view.update_once(frames["z80"])
    for i, a in enumerate(view.scene_summary()["arrows"]):
        m = re.fullmatch(rf"f{i + 1} ([+-]\d+\.\d) kgf", a["label"])
        assert m, a["label"]
        assert abs(float(m.group(1)) - PAPER_F_Z80[i]) <= 0.051


def test_links_join_b_i_and_p_i_and_follow_the_pose(view, geom, frames):
    """closed form, eq. (5)/(7): link i runs from B_i to p + R·P_i, length l_i."""
    for key in ("z80", "tilt", "z80", "tilt"):
        view.update_once(frames[key])
    q = frames["q_tilt"]
    s = view.scene_summary()
    R = rotation_matrix(*q[3:])
    lengths = inverse_kinematics(geom, q)
    for i, link in enumerate(s["links"]):
        assert np.allclose(np.array(link["start_m"]) * CM, geom.B[i], atol=1e-4)
        assert np.allclose(np.array(link["end_m"]) * CM, q[:3] + R @ geom.P[i], atol=1e-4)
        assert link["length_cm"] == pytest.approx(lengths[i], abs=1e-4)
    assert np.allclose(np.array(s["platform"]["position_m"]) * CM, q[:3], atol=1e-6)
    R_scene = vtf.SO3(np.array(s["platform"]["wxyz"])).as_matrix()
    assert np.allclose(R_scene, R, atol=1e-9)
    pose = s["platform"]["pose"]
    assert pose["alpha"] == pytest.approx(5.0) and pose["beta"] == pytest.approx(-4.0)
    # the tilted frame's forces are drawn, not the old ones
    assert np.allclose([a["length_cm"] for a in s["arrows"]],
                       np.abs(frames["tilt"]["f"]) * ARROW_CM_PER_KGF, rtol=1e-5, atol=1e-4)


def test_ghost_shows_the_commanded_pose_and_hides_without_one(view, frames):
    """closed form: the ghost platform sits at pose_cmd; no pose_cmd, no ghost."""
    view.update_once(frames["tilt"])
    s = view.scene_summary()
    q_cmd = frames["q_tilt"] + [1.0, 0, 0.5, 0, 0, 0]
    assert s["ghost"]["visible"]
    assert np.allclose(np.array(s["ghost"]["position_m"]) * CM, q_cmd[:3], atol=1e-6)
    assert np.allclose(vtf.SO3(np.array(s["ghost"]["wxyz"])).as_matrix(), rotation_matrix(*q_cmd[3:]),
                       atol=1e-9)
    assert 0 < s["ghost"]["opacity"] < 1
    frame = dict(frames["tilt"], pose_cmd=None)
    view.update_once(frame)
    assert not view.scene_summary()["ghost"]["visible"]


def test_payload_sphere_at_p1_moves_with_the_platform(view, geom, frames):
    """paper, Fig. 6: the unbalanced 150 kgf mass sits at P_1 and moves with the pose."""
    view.update_once(frames["tilt"])
    s = view.scene_summary()
    assert len(s["payload"]) == 1
    m = s["payload"][0]
    assert m["weight_kgf"] == 150.0 and m["label"] == "150 kgf"
    q = frames["q_tilt"]
    R = rotation_matrix(*q[3:])
    world = np.array(m["world_m"]) * CM
    # sphere centre = P_1 raised above the plate along the platform normal
    rel = world - (q[:3] + R @ geom.P[0])
    assert np.allclose(np.cross(rel, R[:, 2]), 0.0, atol=1e-6) and rel @ R[:, 2] > 0


def test_links_coloured_by_load_margin(view, cfg, frames):
    """property: margin colour runs green → amber → red as min(push, pull) falls."""
    assert margin_colour(1.0) == MARGIN_GREEN_RGB
    assert margin_colour(0.5) == MARGIN_GREEN_RGB
    assert margin_colour(0.25) == MARGIN_AMBER_RGB
    assert margin_colour(0.0) == MARGIN_RED_RGB and margin_colour(-0.3) == MARGIN_RED_RGB
    assert margin_colour(float("nan")) == MARGIN_RED_RGB
    redness = [margin_colour(x)[0] - margin_colour(x)[1] for x in np.linspace(0.0, 0.6, 25)]
    assert all(b <= a for a, b in zip(redness, redness[1:]))
    view.update_once(frames["z80"])
    s = view.scene_summary()
    # paper forces: link 2 (-23.7 kgf) has a large margin → green
    assert s["links"][1]["color"] == MARGIN_GREEN_RGB
    # the loop's margins are used when present: link 3 nearly out of push margin → red-ish
    frame = dict(frames["z80"])
    margins = [list(m) for m in frame["margins"]]
    margins[2] = [0.02 * cfg.actuator.push_capacity, margins[2][1]]
    margins[3] = [-1.0, margins[3][1]]
    frame["margins"] = margins
    view.update_once(frame)
    links = view.scene_summary()["links"]
    assert links[3]["color"] == MARGIN_RED_RGB
    c = links[2]["color"]
    assert c[0] > 200 and c[1] < MARGIN_AMBER_RGB[1]
    # without "margins", they come from f and the actuator (eq. 43/44 radicands)
    frame = dict(frames["z80"])
    del frame["margins"]
    view.update_once(frame)
    push, pull = hydraulics.load_margins(np.array(frame["f"]), cfg.actuator)
    frac = np.minimum(push / cfg.actuator.push_capacity, pull / cfg.actuator.pull_capacity)
    assert np.allclose([l["margin_fraction"] for l in view.scene_summary()["links"]], frac)


def test_status_turns_red_near_the_cond_threshold(view, frames):
    """closed form: cond(D) >= 80 % of cond_halt is shown red; state and cond are in the view."""
    view.update_once(frames["z80"])
    st = view.scene_summary()["status"]
    assert not st["near_threshold"] and st["state"] == "running"
    assert f"{frames['z80']['cond']:.1f}" in st["html"] and "#d32f2f" not in st["html"]
    assert "running" in st["label"]
    view.update_once(dict(frames["z80"], cond=850.0, cond_halt=1000.0))
    st = view.scene_summary()["status"]
    assert st["near_threshold"] and "#d32f2f" in st["html"] and "850.0" in st["html"]
    view.update_once(dict(frames["z80"], cond=700.0, cond_halt=800.0, state="halted",
                          halt_reason="cond(D) 1200 above 1000", warnings=["cond rising fast"]))
    st = view.scene_summary()["status"]
    assert st["near_threshold"] and "halted" in st["label"] and "cond(D) 1200 above 1000" in st["html"]
    assert "cond rising fast" in st["html"]


def test_robust_to_missing_and_bad_keys(view, frames):
    """property: a frame without forces/pose/payload or with NaN forces never breaks the view."""
    view.update_once(frames["z80"])
    view.update_once({"t": 0.0, "state": "idle"})
    s = view.scene_summary()
    assert all(not a["visible"] for a in s["arrows"])
    assert all(a["label"].endswith("n/a") for a in s["arrows"])
    assert s["status"]["state"] == "idle" and s["status"]["cond"] is None
    assert np.allclose(np.array(s["platform"]["position_m"]) * CM, frames["q80"][:3])  # last pose kept
    f = list(frames["z80"]["f"])
    f[1] = float("nan")
    view.update_once(dict(frames["z80"], f=f, pose={"x": "bad"}, margins="x", payload={"masses": 3},
                          cond=None, warnings="not a list"))
    s = view.scene_summary()
    assert not s["arrows"][1]["visible"] and s["arrows"][0]["visible"]
    assert s["links"][1]["color"] == MARGIN_RED_RGB
    with pytest.raises(TypeError):
        view.update_once(None)


def test_update_thread_follows_the_snapshot(view, frames):
    """property: the 30 Hz thread calls snapshot() and applies it; an error does not stop it."""
    view.latest.set(frames["tilt"])
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        s = view.scene_summary()
        if s["timing"]["frames"] >= 5 and abs(s["platform"]["position_m"][2] * CM - 90.0) < 1e-6:
            break
        time.sleep(0.05)
    assert s["timing"]["frames"] >= 5
    assert s["platform"]["position_m"][2] * CM == pytest.approx(90.0)

    calls = {"n": 0}
    good = view.latest

    def flaky():
        calls["n"] += 1
        if calls["n"] % 2:
            raise RuntimeError("snapshot failed")
        return good()

    view._snapshot = flaky
    frames_before = view.timing()["frames"]
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and (view.timing()["errors"] < 2 or view.timing()["frames"] < frames_before + 2):
        time.sleep(0.05)
    assert view.timing()["errors"] >= 2 and view.timing()["frames"] >= frames_before + 2


def test_viser_buffer_holds_the_scene(view, frames):
    """closed form: viser's own Python-side state (its persistent message buffer, what a new client
    replays) holds six arrows whose lengths match the forces, and the share button is off."""
    for key in ("tilt", "z80"):
        view.update_once(frames[key])
    state = buffer_state(view)
    for i in range(6):
        node = state.nodes[f"/forces/f{i + 1}"]
        assert node["type"] == "ArrowMessage" and node["visible"]
        assert _arrow_length_cm(node) == pytest.approx(abs(PAPER_F_Z80[i]) * ARROW_CM_PER_KGF, abs=0.01)
        assert state.nodes[f"/force_labels/f{i + 1}"]["props"]["text"].startswith(f"f{i + 1} ")
    links = state.nodes["/links"]
    assert links["type"] == "BatchedMeshesMessage"
    positions = np.asarray(links["props"]["batched_positions"], dtype=float).reshape(-1, 3)
    scales = np.asarray(links["props"]["batched_scales"], dtype=float).reshape(-1, 3)
    assert positions.shape == (6, 3)
    lengths = inverse_kinematics(Geometry.from_config(view._cfg), frames["q80"])
    assert np.allclose(scales[:, 2] * CM, lengths, atol=1e-4)
    assert state.nodes["/base/plate"]["type"] == "MeshMessage"
    assert state.nodes["/platform/plate"]["type"] == "MeshMessage"
    assert state.theme is not None and state.theme["show_share_button"] is False


def test_headless_client_sees_the_scene_and_halt_button_halts(view, frames):
    """closed form, over viser's websocket on 127.0.0.1: the arrows' points on the wire match the
    forces; pressing HALT calls halt('operator halt (3D view)'); no share tunnel can be requested."""
    view.update_once(frames["z80"])
    state = SceneState()
    uri = f"ws://127.0.0.1:{view.port}"
    with connect(uri, subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5,
                 max_size=None) as ws:
        ws.send(_camera_message())

        def complete():
            try:
                return (all(abs(_arrow_length_cm(state.nodes[f"/forces/f{i + 1}"])
                                - abs(PAPER_F_Z80[i]) * ARROW_CM_PER_KGF) < 0.01 for i in range(6))
                        and any(g["type"] == "GuiButtonMessage" for g in state.gui.values()))
            except KeyError:
                return False

        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not complete():
            try:
                data = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            for m in _decode_frame(data):
                state.apply(m)
        assert complete()
        for i in range(6):
            node = state.nodes[f"/forces/f{i + 1}"]
            rgb = tuple(int(x) for x in np.asarray(node["props"]["colors"]).reshape(-1, 3)[0])
            assert rgb == (COMPRESSION_RGB if PAPER_F_Z80[i] < 0 else TENSION_RGB)
        assert state.theme["show_share_button"] is False
        assert view.scene_summary()["gui"]["share_handler"] is False

        uuid = state.button("HALT")
        ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid,
                                        "updates": {"value": True}}))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not view.halts:
            try:
                ws.recv(timeout=0.1)
            except TimeoutError:
                pass
        assert view.halts == [HALT_REASON]


def test_port_moves_on_when_busy_and_binds_loopback(cfg, frames):
    """property (viser fact): a busy port makes viser take a later one; .port/.url report it."""
    blocker = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    blocker.bind(("127.0.0.1", 0))
    blocker.listen(1)
    busy = blocker.getsockname()[1]
    v = Viewer(cfg, lambda: frames["z80"], lambda reason: None, port=busy, rate_hz=10.0)
    try:
        v.start()
        assert v.port != busy and v.port > busy
        assert v.url == f"http://127.0.0.1:{v.port}"
        assert v.server.get_host() == "127.0.0.1"
        v.start()                                   # idempotent
    finally:
        v.stop()
        blocker.close()
    v.stop()                                        # idempotent
    with pytest.raises(RuntimeError):
        v.update_once(frames["z80"])


def test_rejects_a_bad_rate(cfg):
    """property: the update rate is validated with its unit in the message."""
    with pytest.raises(ValueError, match="Hz"):
        Viewer(cfg, dict, print, rate_hz=0.0)


def test_quaternion_z_to_maps_z_onto_the_direction():
    """closed form: R(q)·e_z = d for any unit d (including −z)."""
    rng = np.random.default_rng(3)
    for d in [*rng.normal(size=(20, 3)), [0, 0, 1.0], [0, 0, -1.0]]:
        d = np.asarray(d, dtype=float) / np.linalg.norm(d)
        R = vtf.SO3(quaternion_z_to(d)).as_matrix()
        assert np.allclose(R[:, 2], d, atol=1e-9)


def test_an_unchanged_frame_is_not_redrawn(view, frames):
    """property: a repeated frame (idle console) costs no scene messages; a changed one redraws."""
    view.update_once(frames["z80"])
    before = view.timing()
    buf = view.server._websock_server._broadcast_buffer
    counter = buf.message_counter
    view.update_once(dict(frames["z80"], t=99.0))       # only t differs: not shown in the scene
    assert view.timing()["unchanged_frames"] == before["unchanged_frames"] + 1
    assert buf.message_counter == counter
    view.update_once(frames["tilt"])
    assert view.timing()["unchanged_frames"] == before["unchanged_frames"] + 1
    assert buf.message_counter > counter
    assert view.scene_summary()["platform"]["position_m"][2] * CM == pytest.approx(90.0)
