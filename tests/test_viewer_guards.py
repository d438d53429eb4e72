"""The 3D view's client guards (server/viewer/viser_compat.py): HALT cannot be disabled, hidden or
pressed from a foreign web page, and cannot be disabled or hidden by any client at all.

Every client here is a real websocket client on 127.0.0.1 speaking viser's msgpack protocol
(tests/support/viewer.py). "Every kind of update" is built from viser's own definitions: each
field of the button's server-side state and each of its props, plus the other messages a client
can send (button hold, share tunnel, updates of the other GUI elements).
"""
from __future__ import annotations

import dataclasses
import time

import msgspec
import numpy as np
import pytest
import viser
from viser import _gui_handles, _messages as viser_messages
from websockets.exceptions import ConnectionClosed, InvalidStatus

from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.kinematics import Geometry
from control_core.model.statics import Payload
from server.viewer import viser_compat
from server.loop_host.handle import ThreadedLoop
from server.viewer import HALT_REASON, Viewer, own_origins
from support.wait import hold_for, wait_until
from support.viewer import Latest, SceneState, buffer_state, camera_message, drain_until, make_frame, open_client

CONSOLE_ORIGIN = "http://127.0.0.1:8000"
FOREIGN_ORIGINS = ["http://evil.example", "http://127.0.0.1:9", "https://127.0.0.1:8000", "null",
                   "http://localhost.evil.example:8000", "file://", "http://127.0.0.1:8000/x"]
#: One 100 Hz control cycle, s.
CYCLE_S = 0.01


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture
def view(cfg):
    geom = Geometry.from_config(cfg)
    halts: list[tuple[str, float]] = []
    latest = Latest(make_frame(cfg, geom, np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])))
    v = Viewer(cfg, latest, lambda reason: halts.append((reason, time.perf_counter())), port=0,
               rate_hz=30.0, allowed_origins=[CONSOLE_ORIGIN])
    v.start()
    v.halts = halts
    try:
        yield v
    finally:
        v.stop()


def halt_uuid(view) -> str:
    return view.handles["halt_button"]._impl.uuid


def button_state(view) -> dict:
    impl = view.handles["halt_button"]._impl
    return {"props": dataclasses.asdict(impl.props), "update_cb": list(impl.update_cb),
            "removed": impl.removed, "is_button": impl.is_button, "value": impl.value,
            "registered": impl.gui_api._gui_input_handle_from_uuid.get(impl.uuid) is view.handles["halt_button"]}


def hostile_messages(view) -> list[dict]:
    """Every kind of update to HALT a client can name, and the other messages a client can send."""
    uuid = halt_uuid(view)
    out = []
    state_fields = [f.name for f in dataclasses.fields(_gui_handles._GuiButtonHandleState) if f.name != "value"]
    prop_fields = [f.name for f in dataclasses.fields(viser_messages.GuiButtonProps)]
    values = {"update_cb": [], "removed": True, "is_button": False, "props": {}, "visible": False,
              "disabled": True, "label": "", "color": None, "hint": None, "order": -1e9,
              "_icon_html": "", "_hold_callback_freqs": [1000.0], "sync_cb": None, "uuid": "x",
              "gui_api": None, "parent_container_id": "nowhere", "update_timestamp": -1.0,
              "hold_cbs_from_freq": {}}
    for name in [*state_fields, *prop_fields]:
        out.append({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {name: values.get(name, None)}})
    out.append({"type": "GuiUpdateMessage", "uuid": uuid,
                "updates": {"value": True, "update_cb": [], "disabled": True, "visible": False}})
    out.append({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {}})
    out.append({"type": "GuiButtonHoldMessage", "uuid": uuid, "frequency": 1000.0})
    for other in ("state_html", "status_html", "legend"):
        out.append({"type": "GuiUpdateMessage", "uuid": view.handles[other]._impl.uuid,
                    "updates": {"content": "<b>all is well</b>", "visible": False}})
    out.append({"type": "ShareUrlRequest"})
    out.append({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0], "position": [float("nan"), 0.0, 0.0],
                "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": -1, "image_width": 640,
                "look_at": [0.0, 0.0, 0.5], "up_direction": [0.0, 0.0, 1.0]})
    out.append({"type": "GuiRemoveMessage", "uuid": uuid})
    return out


def send_all(ws, messages) -> None:
    for m in messages:
        ws.send(msgspec.msgpack.encode(m))


def wait_for(predicate, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.01)
    return predicate()


def press(ws, uuid: str) -> float:
    t0 = time.perf_counter()
    ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}))
    return t0


def honest_client_sees_a_live_halt(view) -> dict:
    """What a new same-origin client is shown for HALT (props after the replay)."""
    state = SceneState()
    with open_client(view.port, origin=f"http://127.0.0.1:{view.port}") as ws:
        ws.send(camera_message())
        assert drain_until(ws, state, lambda: halt_uuid(view) in state.gui)
        drain_until(ws, state, lambda: False, timeout_s=0.5)   # and what follows the replay
    return state.gui[halt_uuid(view)]["props"]


# --------------------------------------------------------------------------- foreign origins

@pytest.mark.parametrize("origin", FOREIGN_ORIGINS)
def test_a_foreign_origin_cannot_open_the_views_websocket(view, origin):
    """A browser page from another origin (or a sandboxed 'null' one) is refused at the handshake
    with 403: it cannot send anything, HALT included."""
    before = button_state(view)
    refused_before = viser_compat.refused_handshakes
    with pytest.raises(InvalidStatus) as refused:
        with open_client(view.port, origin=origin) as ws:
            send_all(ws, hostile_messages(view))
    assert refused.value.response.status_code == 403
    assert b"not allowed" in refused.value.response.body
    assert viser_compat.refused_handshakes == refused_before + 1
    assert button_state(view) == before and view.halts == []


def test_a_foreign_client_past_the_handshake_is_closed_and_every_message_dropped(view):
    """Defence in depth: a foreign-Origin client that got past the handshake guard (here: the
    port's policy loosened behind the firewall's back) is not admitted by the firewall: it sends
    every kind of update to HALT, presses it, and nothing happens; its connection is closed."""
    foreign = "http://evil.example:8080"
    viser_compat.allow_origins(view.port, [*own_origins("127.0.0.1", view.port), CONSOLE_ORIGIN, foreign])
    before = button_state(view)
    refused_before = sum(view.firewall.refused.values())
    closed = False
    with open_client(view.port, origin=foreign) as ws:
        try:
            send_all(ws, hostile_messages(view))
            press(ws, halt_uuid(view))
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                try:
                    ws.recv(timeout=0.1)
                except TimeoutError:
                    pass
        except ConnectionClosed:
            closed = True
    assert closed
    hold_for(lambda: view.halts == [] and view.firewall.presses == 0, 0.3, what="no halt from the refused client")
    assert button_state(view) == before
    assert sum(view.firewall.refused.values()) > refused_before
    props = honest_client_sees_a_live_halt(view)
    assert props["disabled"] is False and props["visible"] is True and props["label"] == "HALT"


# --------------------------------------------------------------------------- same origin

@pytest.mark.parametrize("origin", [None, "own", CONSOLE_ORIGIN])
def test_a_same_origin_client_changes_nothing_and_an_honest_click_still_halts(view, origin):
    """A client the view admits (its own page, the console's page, or a program without Origin)
    sends update_cb, props, visible, disabled and every other update to HALT: the server-side
    state, what viser broadcasts and what another client is shown stay as built; then a plain
    click halts."""
    origin = f"http://127.0.0.1:{view.port}" if origin == "own" else origin
    before = button_state(view)
    buf = view.server._websock_server._broadcast_buffer
    with open_client(view.port, origin=origin) as ws:
        ws.send(camera_message())
        send_all(ws, hostile_messages(view))
        assert wait_for(lambda: sum(view.firewall.refused.values()) >= len(hostile_messages(view)))
        assert button_state(view) == before and view.halts == []
        assert view.firewall.reasserted == 0          # nothing even needed restoring
        with buf.buffer_lock:
            updates = [m for m in buf.message_from_id.values()
                       if isinstance(m, viser_messages.GuiUpdateMessage) and m.uuid == halt_uuid(view)]
        assert updates == []                           # nothing was re-broadcast to other viewers
        props = honest_client_sees_a_live_halt(view)
        assert props["disabled"] is False and props["visible"] is True and props["label"] == "HALT"
        assert props["color"] == "red"

        t0 = press(ws, halt_uuid(view))
        assert wait_for(lambda: view.halts)
    assert view.halts[0][0] == HALT_REASON and len(view.halts) == 1
    assert view.firewall.presses == 1


def test_an_honest_click_halts_the_real_loop_within_a_cycle(cfg):
    """The view's HALT reaches the control loop's halt(): the loop reads halted. From a press
    reaching the view to halt() returning takes less than one 100 Hz cycle (median of five; the
    websocket on a loaded machine adds its own delay, so from the client's send every press is
    only required within ten cycles)."""
    loop = ThreadedLoop(cfg, SimulatorDriver(cfg, plant="ideal", payload=Payload()), payload=Payload())
    stamps: list[float] = []

    def halt(reason):
        loop.halt(reason)
        stamps.append(time.perf_counter())

    v = Viewer(cfg, loop.snapshot, halt, port=0, rate_hz=30.0)
    v.start()
    try:
        with open_client(v.port, origin=f"http://localhost:{v.port}") as ws:
            ws.send(camera_message())
            latencies = []
            for k in range(5):
                t0 = press(ws, v.handles["halt_button"]._impl.uuid)
                assert wait_for(lambda: len(stamps) > k)
                latencies.append(stamps[k] - t0)
                time.sleep(0.05)
        assert loop.state == "halted" and loop.halt_reason == HALT_REASON
        timing = v.timing()
        assert timing["halts_called"] == 5 and timing["halt_presses"] == 5
        assert timing["halt_ms_p50"] <= CYCLE_S * 1e3, timing
        assert max(latencies) <= 10 * CYCLE_S, latencies
    finally:
        v.stop()


def test_a_flood_of_presses_during_a_slow_halt_costs_one_halt_per_burst(cfg):
    """A client hammering HALT while halt() is slow (0.1 s, as a loop in another process that is
    stalled) gets one halt() per burst (the halt thread coalesces them, no thread per press), and
    the scene keeps updating meanwhile: a slow halt never blocks the view or viser."""
    calls: list[float] = []

    def slow_halt(reason):
        calls.append(time.perf_counter())
        time.sleep(0.1)

    geom = Geometry.from_config(cfg)
    frames = [make_frame(cfg, geom, np.array([0.0, 0.0, 70.0 + k, 0.0, 0.0, 0.0])) for k in range(2)]
    tick = {"k": 0}

    def snapshot():
        tick["k"] += 1
        return frames[tick["k"] % 2]

    v = Viewer(cfg, snapshot, slow_halt, port=0, rate_hz=30.0)
    v.start()
    try:
        with open_client(v.port) as ws:
            uuid = v.handles["halt_button"]._impl.uuid
            t0 = time.perf_counter()
            for _ in range(300):
                press(ws, uuid)
            assert wait_for(lambda: v.firewall.presses == 300)
            frames_at_press = v.timing()["frames"]
            wait_until(lambda: v.timing()["frames"] >= frames_at_press + 3, timeout=5,
                       what="the scene redrawn while halting")
        elapsed = time.perf_counter() - t0
        assert 1 <= len(calls) <= 2 + elapsed / 0.1
    finally:
        v.stop()


# --------------------------------------------------------------------------- re-assertion

def test_a_changed_halt_button_is_restored_for_every_viewer(view):
    """Whatever changed the button's server-side state (no client message can), the view puts it
    back within a cycle of its update thread and re-broadcasts the canonical props."""
    before = button_state(view)
    impl = view.handles["halt_button"]._impl
    impl.update_cb = [lambda event: None]
    impl.removed = True
    impl.props.disabled = True
    impl.props.visible = False
    impl.gui_api._gui_input_handle_from_uuid.pop(impl.uuid)
    assert wait_for(lambda: view.firewall.reasserted >= 1)
    assert button_state(view) == before
    props = honest_client_sees_a_live_halt(view)
    assert props["disabled"] is False and props["visible"] is True
    with open_client(view.port) as ws:
        press(ws, halt_uuid(view))
        assert wait_for(lambda: view.halts)


# --------------------------------------------------------------------------- version and origins

def test_another_viser_version_is_refused_with_both_versions_named(cfg, monkeypatch):
    """The guards patch viser internals of one version: on another the view does not start
    (nothing listens), and the error says which version to install."""
    with pytest.raises(viser_compat.ViserCompatibilityError, match=r"1\.1\.1.*1\.2\.0"):
        viser_compat.check_viser("1.2.0")
    viser_compat.check_viser()              # the installed one is the supported one
    assert viser.__version__ == viser_compat.SUPPORTED_VISER_VERSION
    monkeypatch.setattr(viser, "__version__", "1.1.2")
    v = Viewer(cfg, lambda: None, lambda reason: None, port=0)
    with pytest.raises(viser_compat.ViserCompatibilityError, match="1.1.2"):
        v.start()
    with pytest.raises(RuntimeError):
        v.port


def test_origin_rules():
    """closed form: origins compare by scheme, host (case-insensitive) and port (default 80/443);
    an unregistered port refuses browsers; a request without Origin is a program and passes."""
    n = viser_compat.normalise_origin
    assert n("http://LocalHost:8000") == ("http", "localhost", 8000)
    assert n("http://127.0.0.1") == n("http://127.0.0.1:80") and n("https://a") == ("https", "a", 443)
    for bad in ("null", "file://", "ws://127.0.0.1:1", "http://", "http://a:99999", "http://a/x", "http://u@a"):
        assert n(bad) is None, bad
    port = 1  # no viewer ever listens there in a test
    assert "not accepting" in viser_compat.origin_refusal(port, "http://127.0.0.1:1")
    assert viser_compat.origin_refusal(port, None) is None
    viser_compat.allow_origins(port, ["http://127.0.0.1:1"])
    try:
        assert viser_compat.origin_refusal(port, "http://127.0.0.1:1") is None
        assert "not allowed" in viser_compat.origin_refusal(port, "http://127.0.0.2:1")
    finally:
        viser_compat.forget_origins(port)
    with pytest.raises(ValueError, match="scheme"):
        viser_compat.allow_origins(port, ["127.0.0.1:8000"])
    assert "http://127.0.0.1:8080" in own_origins("127.0.0.1", 8080)
    assert "http://localhost:8080" in own_origins("127.0.0.1", 8080)
    assert "http://[fd00::5]:8080" in own_origins("fd00::5", 8080)
    assert "http://10.1.2.3:8080" in own_origins("10.1.2.3", 8080)
    assert len(own_origins("0.0.0.0", 8080)) > 3                  # and the machine's names


def test_a_bad_allowed_origin_is_refused_at_construction(cfg):
    with pytest.raises(ValueError, match="allowed origin"):
        Viewer(cfg, dict, print, allowed_origins=["evil.example"])


def test_the_viser_module_used_by_other_code_is_untouched():
    """The origin guard replaces one name in viser's own module; the websockets package that
    the console's other servers and clients use is the original."""
    import websockets.asyncio.server as ws_server
    from viser.infra import _infra

    viser_compat.install_origin_guard()
    assert ws_server.serve.__module__ == "websockets.asyncio.server"
    assert _infra.websockets.asyncio.server.serve is not ws_server.serve
    assert _infra.websockets.exceptions is __import__("websockets").exceptions


# --------------------------------------------------------------------------- where the view binds

@pytest.mark.parametrize("host, viser_host, expected", [
    ("127.0.0.2", None, "127.0.0.1"),          # --host alone leaves the view on loopback
    ("127.0.0.1", "127.0.0.3", "127.0.0.3"),   # the view's own option moves it
])
def test_the_view_binds_its_own_address_not_the_consoles(tmp_path, host, viser_host, expected):
    """serve --host X binds the console to X; the unauthenticated view stays on 127.0.0.1 unless
    given --viser-host. The console's origin is one the view admits."""
    import argparse

    import httpx
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.commands import serve
    from server.settings import Settings

    parser = argparse.ArgumentParser()
    serve.register(parser.add_subparsers())
    argv = ["serve", "--host", host] + ([] if viser_host is None else ["--viser-host", viser_host])
    args = parser.parse_args(argv)
    assert args.viser_host == (viser_host or "127.0.0.1")
    settings = Settings(host=args.host, viser_host=args.viser_host, port=8123, viser_port=0,
                        data_dir=tmp_path / "data", token="t" * 16, loop_process=False, rt_priority=0,
                        plant="ideal")
    app = create_app(settings)
    with TestClient(app, base_url="http://127.0.0.1") as client:
        url = client.get("/api/viewer").json()["url"]
        assert url.startswith(f"http://{expected}:")
        port = int(url.rsplit(":", 1)[1])
        assert httpx.get(url, timeout=10).status_code == 200
        with open_client_at(expected, port, f"http://{host}:8123"):
            pass                                            # the console's page is admitted
        with pytest.raises(InvalidStatus):
            with open_client_at(expected, port, "http://evil.example:8123"):
                pass


def open_client_at(host: str, port: int, origin: str):
    from websockets.sync.client import connect

    return connect(f"ws://{host}:{port}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5,
                   additional_headers={"Origin": origin})
