"""The holder of control in the 3D view (server/viewer/holder.py): a read-only text "In control"
in the Console panel beside HALT, saying the name in the frames' ``control`` (or "nobody"),
updated within a second of a change; a browser cannot change it."""
from __future__ import annotations

import time

import msgspec
import numpy as np
import pytest

from control_core.config import load_config
from control_core.model.kinematics import Geometry
from server.viewer import Viewer
from server.viewer.holder import holder_text
from support.viewer import Latest, make_frame, open_client


@pytest.fixture
def view():
    cfg = load_config()
    frame = make_frame(cfg, Geometry.from_config(cfg), np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0]))
    latest = Latest({**frame, "control": "alice"})
    v = Viewer(cfg, latest, lambda reason: None, port=0, rate_hz=30.0)
    v.start()
    v.latest, v.frame = latest, frame
    try:
        yield v
    finally:
        v.stop()


def shown_within(view, text: str, seconds: float) -> float:
    """Seconds until the holder's text says `text` (fails after `seconds`)."""
    t0 = time.monotonic()
    handle = view.handles["holder_text"]
    while handle.value != text:
        assert time.monotonic() - t0 < seconds, f"the 3D view still says {handle.value!r}, not {text!r}"
        time.sleep(0.02)
    return time.monotonic() - t0


def test_the_holder_is_shown_read_only_and_follows_within_a_second(view):
    handle = view.handles["holder_text"]
    assert handle.label == "In control" and handle.disabled is True
    shown_within(view, "alice", 1.0)
    view.latest.set({**view.frame, "control": None})
    shown_within(view, "nobody", 1.0)
    view.latest.set({**view.frame, "control": "bob"})
    shown_within(view, "bob", 1.0)
    view.latest.set(view.frame)   # a frame without the field: nobody
    shown_within(view, "nobody", 1.0)


def test_a_browser_cannot_change_the_text(view):
    shown_within(view, "alice", 1.0)
    uuid = view.handles["holder_text"]._impl.uuid
    refused = sum(view.firewall.refused.values())
    with open_client(view.port, origin=f"http://127.0.0.1:{view.port}") as ws:
        for updates in ({"value": "mallory"}, {"disabled": False}, {"visible": False}):
            ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates}))
        deadline = time.monotonic() + 5.0
        while sum(view.firewall.refused.values()) < refused + 3 and time.monotonic() < deadline:
            time.sleep(0.02)
    assert sum(view.firewall.refused.values()) >= refused + 3   # dropped by the view's client firewall
    handle = view.handles["holder_text"]
    assert handle.value == "alice" and handle.disabled is True and handle.visible is True


@pytest.mark.parametrize("holder, text", [("alice", "alice"), (None, "nobody"), ("", "nobody"), (3, "nobody")])
def test_holder_text(holder, text):
    assert holder_text(holder) == text


def test_the_consoles_view_reads_the_holder_with_each_frame():
    """server/operation/runtime.py gives the view the loop's frames with the holder of control added."""
    from server.operation.runtime import _with_holder

    holder = {"name": "alice"}
    frames = _with_holder(lambda: {"state": "idle"}, lambda: holder["name"])
    assert frames() == {"state": "idle", "control": "alice"}
    holder["name"] = None
    assert frames() == {"state": "idle", "control": None}
    assert _with_holder(lambda: None, lambda: "alice")() is None   # no frame yet: none
