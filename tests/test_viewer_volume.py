"""The reachable volume in the 3D view (server/viewer/volume.py): a tick of its checkbox by a real
viser websocket client draws the boundary computed by the core's kernel for the payload and the
orientation of the frames, a new payload redraws it, and a client can do nothing to the checkbox
but tick or untick it (the client firewall, server/viewer/viser_compat.py)."""
from __future__ import annotations

import msgspec
import numpy as np
import pytest

from control_core.config import load_config
from control_core.model.kinematics import Geometry
from control_core.model.statics import Payload, unbalanced_payload
from control_core.safety.reach import reach_shell
from server.viewer import Viewer
from server.viewer import volume as vol
from support.viewer import Latest, make_frame, open_client
from support.wait import hold_for, wait_until


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture
def view(cfg):
    geom = Geometry.from_config(cfg)
    latest = Latest(make_frame(cfg, geom, np.array([0.0, 0.0, 90.0, 0.0, 0.0, 0.0]), state="holding"))
    v = Viewer(cfg, latest, lambda reason: None, port=0, rate_hz=30.0)
    v.start()
    v.latest, v.geom = latest, geom
    try:
        yield v
    finally:
        v.stop()


def tick(ws, view, updates) -> None:
    uuid = view.handles["volume"].checkbox._impl.uuid
    ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates}))


def expected(cfg, geom, payload, angles):
    stroke = cfg.links.max_length_cm - cfg.links.min_length_cm
    return reach_shell(cfg, geom, payload, np.array(cfg.motion.neutral_pose[:3], float), angles,
                       1000.0, vol.SEARCH_STROKES * stroke, vol.SUBDIVISIONS)


def test_a_tick_draws_the_kernels_boundary_and_a_new_payload_redraws_it(cfg, view):
    volume = view.handles["volume"]
    assert volume.node is None and not volume.shown
    with open_client(view.port) as ws:
        tick(ws, view, {"value": True})
        wait_until(lambda: volume.computations >= 1, timeout=60, what="the volume computed")
    shell = expected(cfg, view.geom, unbalanced_payload(view.geom), np.zeros(3))
    np.testing.assert_allclose(np.asarray(volume.node.vertices, float), shell.vertices_cm * 0.01, atol=1e-6)
    np.testing.assert_array_equal(volume.node.faces, shell.faces)
    assert volume.node.visible and volume.checkbox.value is True
    assert "150 kgf" in volume.note.content

    frame = make_frame(cfg, view.geom, np.array([0.0, 0.0, 90.0, 0.0, 0.0, 0.0]), state="holding")
    frame["payload"] = Payload().to_document()
    view.latest.set(frame)
    wait_until(lambda: volume.computations >= 2, timeout=60, what="the volume recomputed for the new payload")
    bare = expected(cfg, view.geom, Payload(), np.zeros(3))
    np.testing.assert_allclose(np.asarray(volume.node.vertices, float), bare.vertices_cm * 0.01, atol=1e-6)
    assert bare.radius_cm.sum() > shell.radius_cm.sum()

    volume.show(False)
    wait_until(lambda: not volume.node.visible, timeout=5, what="the volume hidden")


def test_a_turn_below_the_angle_step_keeps_the_surface_a_larger_one_redraws_it(cfg, view):
    volume = view.handles["volume"]
    volume.show(True)
    wait_until(lambda: volume.computations == 1, timeout=60, what="the volume computed")
    small = np.radians(0.3 * vol.ANGLE_STEP_DEG)
    view.latest.set(make_frame(cfg, view.geom, np.array([0.0, 0.0, 90.0, small, 0.0, 0.0]), state="holding"))
    hold_for(lambda: volume.computations == 1, 1.5 * vol.MIN_INTERVAL_S, what="no recomputation")
    turn = np.radians(5 * vol.ANGLE_STEP_DEG)
    view.latest.set(make_frame(cfg, view.geom, np.array([0.0, 0.0, 90.0, turn, 0.0, 0.0]), state="holding"))
    wait_until(lambda: volume.computations == 2, timeout=60, what="the volume recomputed for the turn")
    np.testing.assert_allclose(volume.shell.angles_rad, [turn, 0.0, 0.0], atol=1e-12)


HOSTILE = [{"value": "yes"}, {"value": 1}, {"value": None}, {"value": True, "disabled": True},
           {"visible": False}, {"label": "HALT"}, {}]


def test_a_client_can_only_tick_or_untick_the_checkbox(view):
    """Any other value (not a bool), any other field, or a bool with another field: dropped."""
    volume = view.handles["volume"]
    before = sum(view.firewall.refused.values())
    with open_client(view.port) as ws:
        for updates in HOSTILE:
            tick(ws, view, updates)
        wait_until(lambda: sum(view.firewall.refused.values()) >= before + len(HOSTILE), timeout=10,
                   what="every update dropped")
    assert not volume.shown and volume.checkbox.value is False
    assert volume.checkbox.label == vol.LABEL and volume.checkbox.visible and not volume.checkbox.disabled
