"""The viser 3D view: server/viewer/ drawing server/viewer/scene.py's geometry.

Frames are computed from the real core (kinematics + statics with the paper's unbalanced payload)
and the scene is checked three ways: through the viser handles the view drew into
(tests/support/viewer.scene_summary), through viser's own Python-side persistent message buffer,
and through a headless websocket client that speaks viser's wire protocol on 127.0.0.1 (it also
presses HALT). The client guards are tested in tests/test_viewer_guards.py.
"""
from __future__ import annotations

import re
import socket
import time

import msgspec
import numpy as np
import pytest
import viser.transforms as vtf
from viser import _messages as viser_messages

from control_core.model import hydraulics
from control_core.config import load_config
from control_core.model.kinematics import Geometry, inverse_kinematics, rotation_matrix
from server.viewer import scene as sc
from server import viewer as viewer_module
from server.viewer.scene import (ARROW_M_PER_KGF, ARROW_MIN_M, COMPRESSION_RGB, MARGIN_AMBER_RGB,
                          MARGIN_GREEN_RGB, MARGIN_RED_RGB, TENSION_RGB, margin_colour, quaternion_z_to)
from server.viewer import HALT_REASON, Viewer
from support.viewer import (CM, Latest, SceneState, arrow_length_cm, buffer_state, camera_message,
                            drain_until, make_frame, open_client, scene_summary)

# paper, unbalanced payload (150 kgf at P_1) at [0, 0, 80, 0, 0, 0]: static link forces, kgf.
PAPER_F_Z80 = np.array([-112.45, -23.72, -67.95, -20.74, 8.13, -127.81])


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def geom(cfg):
    return Geometry.from_config(cfg)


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


# --------------------------------------------------------------------------- tests

def test_scene_holds_base_platform_six_links_and_six_arrows(view, frames):
    """closed form: the scene tree after a few updates."""
    for _ in range(3):
        view.update_once(frames["z80"])
    s = scene_summary(view)
    nodes = set(s["nodes"])
    for name in ["/base/plate", "/platform", "/platform/plate", "/ghost/plate", "/status", "/links"]:
        assert name in nodes
    assert len(s["links"]) == 6
    for i in range(1, 7):
        assert {f"/forces/f{i}", f"/force_labels/f{i}", f"/base/joints/B{i}",
                f"/platform/joints/P{i}", f"/base/joint_labels/B{i}", f"/platform/joint_labels/P{i}"} <= nodes
    assert [j["label"] for j in s["base_joints"]] == [f"B{i}" for i in range(1, 7)]
    assert [j["label"] for j in s["platform_joints"]] == [f"P{i}" for i in range(1, 7)]
    # the scale is documented, in the scene's unit, where the operator and the reader look
    assert f"{ARROW_M_PER_KGF:g} m per kgf" in sc.__doc__
    assert f"{ARROW_M_PER_KGF:g} m per kgf" in s["gui"]["legend"] and "metres" in s["gui"]["legend"]
    assert "cm per" not in s["gui"]["legend"] and "cm per" not in sc.__doc__


def test_plates_at_table1_geometry(view, geom, frames):
    """paper, Table 1: plate corners are B_i (R_B = 84 cm) and P_i (R_P = 56 cm)."""
    view.update_once(frames["z80"])
    s = scene_summary(view)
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


def expected_arrow_m(f):
    return np.maximum(np.abs(np.asarray(f, dtype=float)) * ARROW_M_PER_KGF, ARROW_MIN_M)


def test_arrow_lengths_match_paper_forces(view, frames):
    """paper, unbalanced payload at z = 80: f = [-112.45, -23.72, -67.95, -20.74, 8.13, -127.81] kgf;
    arrow length = |f| · 0.004 m/kgf, at least 0.06 m (link 5's 8.13 kgf would be 0.033 m)."""
    view.update_once(frames["z80"])
    arrows = scene_summary(view)["arrows"]
    lengths = np.array([a["length_m"] for a in arrows])
    assert np.allclose(lengths, expected_arrow_m(PAPER_F_Z80), atol=0.01 * ARROW_M_PER_KGF + 1e-6)
    assert lengths[4] == pytest.approx(ARROW_MIN_M, abs=1e-6)
    assert lengths[5] == pytest.approx(127.81 * ARROW_M_PER_KGF, abs=1e-4)      # 0.51 m
    assert np.allclose(lengths, expected_arrow_m(frames["z80"]["f"]), rtol=1e-5, atol=1e-6)


def test_tiny_forces_keep_a_visible_arrow_and_zero_has_none(view, frames):
    """closed form: 0.01 kgf still draws ARROW_MIN_M along the link; 0 kgf and NaN draw nothing."""
    f = [0.01, -0.01, 0.0, float("nan"), 1.0, -300.0]
    view.update_once(dict(frames["z80"], f=f))
    arrows = scene_summary(view)["arrows"]
    assert [a["visible"] for a in arrows] == [True, True, False, False, True, True]
    assert arrows[0]["length_m"] == pytest.approx(ARROW_MIN_M) and arrows[1]["length_m"] == pytest.approx(ARROW_MIN_M)
    assert arrows[0]["kind"] == "tension" and arrows[1]["kind"] == "compression"
    assert arrows[4]["length_m"] == pytest.approx(ARROW_MIN_M)
    assert arrows[5]["length_m"] == pytest.approx(300.0 * ARROW_M_PER_KGF)
    for a in arrows:
        if a["visible"]:
            assert 0 < a["head_length_m"] <= 0.5 * a["length_m"] + 1e-6
    assert arrows[2]["label"] == "f3 +0.0 kgf" and arrows[3]["label"] == "f4 n/a"


def test_force_labels_sit_beside_their_arrows_at_the_link_midpoints(view, frames, geom):
    """closed form: each label is beside its arrow's centre (outwards), which is beside the
    midpoint of its own link, and follows the link as the platform moves."""
    for key in ("z80", "tilt"):
        view.update_once(frames[key])
        s = scene_summary(view)
        for link, a in zip(s["links"], s["arrows"]):
            mid = 0.5 * (np.array(link["start_m"]) + np.array(link["end_m"]))
            centre = 0.5 * (np.array(a["start_m"]) + np.array(a["end_m"]))
            label = np.array(a["label_m"])
            assert np.linalg.norm(centre - mid) == pytest.approx(sc.ARROW_OFFSET_M, abs=1e-6)
            assert np.linalg.norm(label - mid) == pytest.approx(sc.ARROW_OFFSET_M + sc.LABEL_OFFSET_M, abs=1e-6)
            # nearer its own link's midpoint than any other link's
            mids = [0.5 * (np.array(l["start_m"]) + np.array(l["end_m"])) for l in s["links"]]
            assert int(np.argmin([np.linalg.norm(label - m) for m in mids])) == link["link"] - 1


def test_arrow_colours_and_directions_tell_compression_from_tension(view, frames, geom):
    """paper, unbalanced at z = 80: links 1-4 and 6 in compression, link 5 (+8.13 kgf) in tension."""
    view.update_once(frames["z80"])
    s = scene_summary(view)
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
    for i, a in enumerate(scene_summary(view)["arrows"]):
        m = re.fullmatch(rf"f{i + 1} ([+-]\d+\.\d) kgf", a["label"])
        assert m, a["label"]
        assert abs(float(m.group(1)) - PAPER_F_Z80[i]) <= 0.051


def test_links_join_b_i_and_p_i_and_follow_the_pose(view, geom, frames):
    """closed form, eq. (5)/(7): link i runs from B_i to p + R·P_i, length l_i."""
    for key in ("z80", "tilt", "z80", "tilt"):
        view.update_once(frames[key])
    q = frames["q_tilt"]
    s = scene_summary(view)
    R = rotation_matrix(*q[3:])
    lengths = inverse_kinematics(geom, q)
    for i, link in enumerate(s["links"]):
        assert np.allclose(np.array(link["start_m"]) * CM, geom.B[i], atol=1e-4)
        assert np.allclose(np.array(link["end_m"]) * CM, q[:3] + R @ geom.P[i], atol=1e-4)
        assert link["length_cm"] == pytest.approx(lengths[i], abs=1e-4)
    assert np.allclose(np.array(s["platform"]["position_m"]) * CM, q[:3], atol=1e-6)
    R_scene = vtf.SO3(np.array(s["platform"]["wxyz"])).as_matrix()
    assert np.allclose(R_scene, R, atol=1e-9)
    # the tilted frame's forces are drawn, not the old ones
    assert np.allclose([a["length_m"] for a in s["arrows"]], expected_arrow_m(frames["tilt"]["f"]),
                       rtol=1e-5, atol=1e-6)


def test_ghost_shows_the_commanded_pose_and_hides_without_one(view, frames):
    """closed form: the ghost platform sits at pose_cmd; no pose_cmd, no ghost."""
    view.update_once(frames["tilt"])
    s = scene_summary(view)
    q_cmd = frames["q_tilt"] + [1.0, 0, 0.5, 0, 0, 0]
    assert s["ghost"]["visible"]
    assert np.allclose(np.array(s["ghost"]["position_m"]) * CM, q_cmd[:3], atol=1e-6)
    assert np.allclose(vtf.SO3(np.array(s["ghost"]["wxyz"])).as_matrix(), rotation_matrix(*q_cmd[3:]),
                       atol=1e-9)
    assert 0 < s["ghost"]["opacity"] < 1
    frame = dict(frames["tilt"], pose_cmd=None)
    view.update_once(frame)
    assert not scene_summary(view)["ghost"]["visible"]


def test_payload_sphere_at_p1_moves_with_the_platform(view, geom, frames):
    """paper, Fig. 6: the unbalanced 150 kgf mass sits at P_1 and moves with the pose."""
    view.update_once(frames["tilt"])
    s = scene_summary(view)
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
    s = scene_summary(view)
    # paper forces: link 2 (-23.7 kgf) has a large margin → green
    assert s["links"][1]["color"] == MARGIN_GREEN_RGB
    # the loop's margins are used when present: link 3 nearly out of push margin → red-ish
    frame = dict(frames["z80"])
    margins = [list(m) for m in frame["margins"]]
    margins[2] = [0.02 * cfg.actuator.push_capacity, margins[2][1]]
    margins[3] = [-1.0, margins[3][1]]
    frame["margins"] = margins
    view.update_once(frame)
    links = scene_summary(view)["links"]
    assert links[3]["color"] == MARGIN_RED_RGB
    c = links[2]["color"]
    assert c[0] > 200 and c[1] < MARGIN_AMBER_RGB[1]
    # without "margins", they come from f and the actuator (eq. 43/44 radicands)
    frame = dict(frames["z80"])
    del frame["margins"]
    view.update_once(frame)
    push, pull = hydraulics.load_margins(np.array(frame["f"]), cfg.actuator)
    frac = np.minimum(push / cfg.actuator.push_capacity, pull / cfg.actuator.pull_capacity)
    assert [l["color"] for l in scene_summary(view)["links"]] == [margin_colour(float(x)) for x in frac]


def test_status_turns_red_near_the_cond_threshold(view, frames):
    """closed form: cond(D) >= 80 % of cond_halt is shown red; state and cond are in the view."""
    view.update_once(frames["z80"])
    st = scene_summary(view)["status"]
    assert not st["near_threshold"] and "state: running" in st["label"] and "RUNNING" in st["state_html"]
    assert f"{frames['z80']['cond']:.1f}" in st["html"] and "#d32f2f" not in st["html"]
    assert "running" in st["label"]
    view.update_once(dict(frames["z80"], cond=850.0, cond_halt=1000.0))
    st = scene_summary(view)["status"]
    assert st["near_threshold"] and "#d32f2f" in st["html"] and "850.0" in st["html"]
    view.update_once(dict(frames["z80"], cond=700.0, cond_halt=800.0, state="halted",
                          halt_reason="cond(D) 1200 above 1000", warnings=["cond rising fast"]))
    st = scene_summary(view)["status"]
    assert st["near_threshold"] and "halted" in st["label"] and "cond(D) 1200 above 1000" in st["html"]
    assert "cond rising fast" in st["html"]


@pytest.mark.parametrize("state", sorted(sc.STATE_STYLES))
def test_every_console_state_has_its_colour_and_words(view, frames, state):
    """closed form: the platform plate and the state panel take the state's style, by name, for
    the states of today's loop and those of park/engage/stream (docs/API.md) alike."""
    view.update_once(dict(frames["z80"], state=state))
    s = scene_summary(view)
    style = sc.STATE_STYLES[state]
    assert s["platform"]["color"] == style.platform_rgb
    assert style.text_hex in s["status"]["state_html"] and state.upper() in s["status"]["state_html"]
    assert style.words in s["status"]["state_html"]


def test_state_colours_mark_motion_streaming_and_halts_and_stay_neutral_at_rest():
    """property (ISA-101: neutral for normal, colour for what needs attention): states at rest
    share the neutral plate; motion, streaming and halted each differ from it and from each other."""
    rest = {sc.STATE_STYLES[k].platform_rgb for k in ("idle", "done", "parked")}
    assert len(rest) == 1
    neutral = rest.pop()
    moving = sc.STATE_STYLES["moving"].platform_rgb
    streaming = sc.STATE_STYLES["streaming"].platform_rgb
    halted = sc.STATE_STYLES["halted"].platform_rgb
    assert len({neutral, moving, streaming, halted}) == 4
    assert sc.STATE_STYLES["parking"].platform_rgb != neutral
    assert sc.STATE_STYLES["holding"].platform_rgb not in (neutral, halted)
    assert halted[0] > max(halted[1:]) + 80                    # red
    unknown = sc.state_style("levitating")
    assert "levitating" in unknown.words and unknown.platform_rgb == neutral


def test_robust_to_missing_and_bad_keys(view, frames):
    """property: a frame without forces/pose/payload or with NaN forces never breaks the view."""
    view.update_once(frames["z80"])
    view.update_once({"t": 0.0, "state": "idle"})
    s = scene_summary(view)
    assert all(not a["visible"] for a in s["arrows"])
    assert all(a["label"].endswith("n/a") for a in s["arrows"])
    assert "state: idle" in s["status"]["label"] and "cond(D) n/a" in s["status"]["label"]
    assert np.allclose(np.array(s["platform"]["position_m"]) * CM, frames["q80"][:3])  # last pose kept
    f = list(frames["z80"]["f"])
    f[1] = float("nan")
    view.update_once(dict(frames["z80"], f=f, pose={"x": "bad"}, margins="x", payload={"masses": 3},
                          cond=None, warnings="not a list"))
    s = scene_summary(view)
    assert not s["arrows"][1]["visible"] and s["arrows"][0]["visible"]
    assert s["links"][1]["color"] == MARGIN_RED_RGB
    with pytest.raises(TypeError):
        view.update_once(None)


def test_update_thread_follows_the_snapshot(view, frames):
    """property: the 30 Hz thread calls snapshot() and applies it; an error does not stop it."""
    view.latest.set(frames["tilt"])
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        s = scene_summary(view)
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
        assert arrow_length_cm(node) == pytest.approx(expected_arrow_m(PAPER_F_Z80[i]) * CM, abs=0.01)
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
    with open_client(view.port) as ws:
        ws.send(camera_message())

        def complete():
            try:
                return (all(abs(arrow_length_cm(state.nodes[f"/forces/f{i + 1}"])
                                - expected_arrow_m(PAPER_F_Z80[i]) * CM) < 0.01 for i in range(6))
                        and any(g["type"] == "GuiButtonMessage" for g in state.gui.values()))
            except KeyError:
                return False

        assert drain_until(ws, state, complete)
        for i in range(6):
            node = state.nodes[f"/forces/f{i + 1}"]
            rgb = tuple(int(x) for x in np.asarray(node["props"]["colors"]).reshape(-1, 3)[0])
            assert rgb == (COMPRESSION_RGB if PAPER_F_Z80[i] < 0 else TENSION_RGB)
        assert state.theme["show_share_button"] is False
        handlers = view.server._websock_server._incoming_handlers
        assert viser_messages.ShareUrlRequest not in handlers and viser_messages.ShareUrlDisconnect not in handlers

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


def test_embedded_layout_panel_minimised_halt_in_its_corner_camera_fitted(view, frames, cfg, geom):
    """closed form: what a new client replays: viser's control panel minimised, HALT and the state
    in a small floating panel in the top-right corner, the initial camera fitted to the scene."""
    view.update_once(frames["z80"])
    state = buffer_state(view)
    kinds = state.kinds
    assert "GuiSetPanelCollapsedMessage" in kinds and "GuiPanelMessage" in kinds
    buf = view.server._websock_server._broadcast_buffer
    with buf.buffer_lock:
        messages = [buf.message_from_id[k] for k in sorted(buf.message_from_id)]
    collapsed = [m for m in messages if type(m).__name__ == "GuiSetPanelCollapsedMessage"]
    assert collapsed and collapsed[-1].collapsed is True
    positions = [m for m in messages if type(m).__name__ == "GuiSetPanelPositionMessage"]
    assert positions and positions[-1].position["kind"] == "float"
    assert positions[-1].position["x"] < 0 and positions[-1].position["y"] >= 0     # top right
    fit = view.handles["camera"]
    cam = view.server.initial_camera
    assert np.allclose(cam.position, fit.position) and np.allclose(cam.look_at, fit.look_at)
    assert cam.fov == pytest.approx(fit.fov_rad)
    # the whole workspace projects inside the frustum the camera was fitted for
    pts = sc.scene_points(geom, cfg.links.min_length_cm, cfg.links.max_length_cm)
    back = np.array(fit.position) - np.array(fit.look_at)
    dist = np.linalg.norm(back)
    back /= dist
    right = np.cross([0, 0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    rel = pts - np.array(fit.position)
    depth = -(rel @ back)
    assert np.all(depth > 0)
    tv = np.tan(fit.fov_rad / 2)
    assert np.max(np.abs(rel @ up) / (depth * tv)) <= 1.0
    assert np.max(np.abs(rel @ right) / (depth * tv * 4 / 3)) <= 1.0
    # and fills it: not a speck in the distance
    assert max(np.max(np.abs(rel @ up) / (depth * tv)), np.max(np.abs(rel @ right) / (depth * tv * 4 / 3))) > 0.85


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


def test_wxyz_from_angles_is_eq1_rotation():
    """closed form: the quaternion of Rz(α)·Ry(β)·Rx(γ), eq. (1), for angles over the full circle."""
    rng = np.random.default_rng(5)
    for alpha, beta, gamma in [*rng.uniform(-np.pi, np.pi, size=(50, 3)), (0, 0, 0), (np.pi, 0, 0)]:
        q = sc.wxyz_from_angles(alpha, beta, gamma)
        assert np.linalg.norm(q) == pytest.approx(1.0) and q[0] >= 0
        assert np.allclose(vtf.SO3(q).as_matrix(), rotation_matrix(alpha, beta, gamma), atol=1e-12)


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
    assert scene_summary(view)["platform"]["position_m"][2] * CM == pytest.approx(90.0)
