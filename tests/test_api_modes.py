"""Operating modes through a real console on loopback: park, engage and move over REST, pose
streams over the websocket and over UDP (`serve --stream-udp`), stream loss, a second source.

Sources: the park and neutral poses of the configuration ([motion]); link lengths by inverse
kinematics, eq. (7), of the pose the console estimates (ideal plant: perfect sensors)."""
from __future__ import annotations

import json
import math
import socket
import time

import httpx
import numpy as np
import pytest
import websockets.sync.client as ws_client
from support import modes
from support.wait import hold_for, wait_until

from control_core.config import load_config
from control_core.model.kinematics import Geometry, inverse_kinematics

CFG = load_config()
GEOM = Geometry.from_config(CFG)
POSE = ("x", "y", "z", "alpha", "beta", "gamma")


def q_of(pose: dict) -> np.ndarray:
    return np.array([pose["x"], pose["y"], pose["z"], math.radians(pose["alpha"]), math.radians(pose["beta"]),
                     math.radians(pose["gamma"])])


def lengths_of(pose: dict) -> np.ndarray:
    return inverse_kinematics(GEOM, q_of(pose))


def as_pose(values) -> dict:
    return dict(zip(POSE, (float(v) for v in values)))


@pytest.fixture(scope="module")
def modes_console(tmp_path_factory):
    from support.console import Console
    import secrets
    base = tmp_path_factory.mktemp("modes-console")
    c = Console(base / "data", secrets.token_urlsafe(24),
                ["--plant", "ideal", "--no-viewer", "--stream-udp", "0"], base / "console.log")
    m = c.wait_log(r"pose stream listening on udp://127\.0\.0\.1:(\d+)")
    c.udp_port = int(m.group(1))
    yield c
    c.stop()


def to_state(modes_console, c: httpx.Client, states: tuple[str, ...], timeout: float = 40.0) -> dict:
    return modes_console.wait_state(states, timeout)


def ensure_holding(modes_console, c: httpx.Client) -> None:
    modes.ensure_holding(modes_console, c, timeout=40.0)


def test_park_engage_move_over_rest(modes_console):
    with modes_console.client() as c:
        assert c.post("/api/park").status_code == 200
        to_state(modes_console, c, ("parked",))
        pose = c.get("/api/state").json()["pose"]
        park = np.array(CFG.motion.park_pose, float)
        park[3:] = np.radians(park[3:])
        np.testing.assert_allclose(lengths_of(pose), inverse_kinematics(GEOM, park), atol=0.1)
        r = c.post("/api/engage")
        assert r.status_code == 200 and r.json()["state"] == "moving", r.text
        to_state(modes_console, c, ("holding",))
        target = {"x": 2.0, "y": -1.5, "z": 96.0, "alpha": 2.0, "beta": -1.0, "gamma": 3.0}
        r = c.post("/api/move", json={"pose": target, "speed_scale": 0.8})
        assert r.status_code == 200, r.text
        to_state(modes_console, c, ("holding",))
        wait_until(lambda: np.allclose(lengths_of(c.get("/api/state").json()["pose"]), lengths_of(target), rtol=0, atol=0.1),
                   timeout=5, what="the held pose at the target (links within 0.1 cm)",
                   detail=lambda: c.get("/api/state").json()["pose"])


def test_refusals_name_the_reason_and_change_nothing(modes_console):
    with modes_console.client() as c:
        ensure_holding(modes_console, c)
        before = c.get("/api/state").json()
        r = c.post("/api/move", json={"pose": {"x": 0, "y": 0, "z": 124, "alpha": 0, "beta": 0, "gamma": 0}})
        assert r.status_code == 422 and "length" in r.text, r.text
        r = c.post("/api/move", json={"pose": {"x": 0, "y": 0, "z": 95, "alpha": 0, "beta": 0, "gamma": 0},
                                      "speed_scale": 1.5})
        assert r.status_code == 422 and "speed_scale" in r.text
        r = c.post("/api/move", json={"pose": {"x": 0, "y": 0, "z": 95, "alpha": 0, "beta": 0}})
        assert r.status_code == 422 and "gamma" in r.text
        assert c.post("/api/stream/stop").status_code == 409

        def unchanged() -> bool:
            after = c.get("/api/state").json()
            return after["state"] == "holding" and np.allclose(lengths_of(after["pose"]), lengths_of(before["pose"]),
                                                               rtol=0, atol=0.05)
        hold_for(unchanged, 0.2, what="holding at the same pose after the refusals")
    with modes_console.client(auth=False) as anon:
        for path in ("/api/park", "/api/engage", "/api/stream/start", "/api/stream/stop"):
            assert anon.post(path, json={}).status_code == 401, path
        assert anon.post("/api/move", json={"pose": as_pose([0, 0, 90, 0, 0, 0])}).status_code == 401


def sines(t: float) -> list[float]:
    amp = [3.0, 3.0, 4.0, 3.0, 3.0, 3.0]
    freq = [0.21, 0.17, 0.13, 0.19, 0.23, 0.11]
    base = CFG.motion.neutral_pose
    return [b + a * math.sin(2 * math.pi * f * t) for b, a, f in zip(base, amp, freq)]


def collect_frames(modes_console, seconds: float) -> list[dict]:
    frames = []
    with ws_client.connect(modes_console.ws_url, open_timeout=10) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            frames.append(json.loads(ws.recv(timeout=5)))
    return frames


def test_websocket_stream_of_sines_is_followed(modes_console):
    with modes_console.client() as c:
        ensure_holding(modes_console, c)
        assert c.post("/api/stream/start", json={"controller": "computed_force"}).status_code == 200
        with ws_client.connect(modes_console.url.replace("http", "ws") + "/ws/stream", open_timeout=10) as ws:
            ws.send(json.dumps({"token": modes_console.token}))
            t0 = time.monotonic()
            n = 0
            with ws_client.connect(modes_console.ws_url, open_timeout=10) as tel:
                frames = []
                while (t := time.monotonic() - t0) < 8.0:
                    ws.send(json.dumps({"pose": as_pose(sines(t))}))
                    n += 1
                    time.sleep(max(0.0, t0 + n / 60 - time.monotonic()))
                    try:
                        while True:
                            frames.append(json.loads(tel.recv(timeout=0)))
                    except TimeoutError:
                        pass
        state = c.get("/api/state").json()
        assert state["state"] == "streaming", state
        moving = [f for f in frames if f["state"] == "streaming"]
        assert len(moving) > 100
        motion = moving[-1]["motion"]
        assert motion["kind"] == "stream" and motion["stream"]["source"].startswith("ws:")
        # The count now (the last telemetry frame read may be older than the last targets sent).
        assert motion["stream"]["limited"] == 0 and state["stream"]["received"] >= 0.9 * n, state["stream"]
        errors = [max(abs(x - r) for x, r in zip(f["xi"], f["r"])) for f in moving[60:]]
        assert float(np.percentile(errors, 99)) < 1.5  # a first-order lag of τ ≈ 0.16 s
        assert c.post("/api/stream/stop").json()["state"] == "holding"


def test_udp_stream_and_a_second_source_refused(modes_console):
    with modes_console.client() as c:
        ensure_holding(modes_console, c)
        assert c.post("/api/stream/start", json={}).status_code == 200
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with sender:
            t0 = time.monotonic()
            k = 0
            while time.monotonic() - t0 < 2.0:
                sender.sendto(",".join(repr(v) for v in sines(k / 60)).encode(), ("127.0.0.1", modes_console.udp_port))
                sender.sendto(b"garbled,datagram", ("127.0.0.1", modes_console.udp_port))
                k += 1
                time.sleep(1 / 60)
            # A second source while the first is active: refused and counted.
            with ws_client.connect(modes_console.url.replace("http", "ws") + "/ws/stream", open_timeout=10) as ws:
                ws.send(json.dumps({"token": modes_console.token}))
                ws.send(json.dumps({"pose": as_pose(sines(0))}))
                reply = json.loads(ws.recv(timeout=5))
                assert reply["followed"] is False and "is active" in reply["reason"]
                # Longer than a target may be (1024 characters), within the websocket's message
                # bound (4 KiB; longer closes the connection: tests/test_ws_message_limits.py).
                ws.send("[" * 4000)
                assert "error" in json.loads(ws.recv(timeout=5))
        snap = collect_frames(modes_console, 0.3)[-1]
        assert snap["state"] == "streaming"
        counts = snap["motion"]["stream"]
        assert counts["source"].startswith("udp:127.0.0.1:")
        assert counts["received"] >= 0.8 * k and counts["dropped"] >= k
        assert c.post("/api/stream/stop").status_code == 200


def test_stream_loss_holds_then_parks(modes_console):
    with modes_console.client() as c:
        ensure_holding(modes_console, c)
        assert c.post("/api/stream/start", json={}).status_code == 200
        with ws_client.connect(modes_console.url.replace("http", "ws") + "/ws/stream", open_timeout=10) as ws:
            ws.send(json.dumps({"token": modes_console.token}))
            for k in range(10):
                ws.send(json.dumps({"pose": as_pose(sines(k / 60))}))
                time.sleep(1 / 60)
        frames: list[dict] = []

        def held() -> dict | None:
            frames[:] = collect_frames(modes_console, 0.1)
            return next((f for f in frames if f["state"] == "streaming" and f["motion"]["stream"]["held"]), None)
        wait_until(held, timeout=CFG.motion.stream_timeout_ms / 1e3 + 5, what="the lost stream held",
                   detail=lambda: (frames[-1]["state"], frames[-1].get("halt_reason")) if frames else None)
        to_state(modes_console, c, ("parking", "parked"), timeout=CFG.motion.stream_park_s + 5)
        to_state(modes_console, c, ("parked",), timeout=40)


def test_websocket_stream_needs_the_token(modes_console):
    with ws_client.connect(modes_console.url.replace("http", "ws") + "/ws/stream", open_timeout=10) as ws:
        ws.send(json.dumps({"token": "wrong"}))
        with pytest.raises(Exception):
            ws.recv(timeout=5)
    assert ws.close_code == 1008
