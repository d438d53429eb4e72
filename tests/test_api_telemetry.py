"""Live telemetry (WS /ws/telemetry): frame shape and rate, slow and stuck clients.

Sources: docs/API.md Websocket (frame fields, at least 20 frames per second, a slow client misses
frames instead of slowing the loop); the console's requirements (rate configurable up to 100 Hz; a slow or stuck
client loses frames, it never delays the loop or other clients).
"""
from __future__ import annotations

import asyncio
import base64
import json
import os
import socket
import time

import pytest
from support.timing import NoiseProbe
from websockets.sync.client import connect

from server.api.models.telemetry import TelemetryFrame
from server.api.routers.telemetry import Mailbox, TelemetryHub

SNAPSHOT = {"t": 0.5, "state": "running", "xi": [1.0] * 6, "r": [1.1] * 6, "u": [0.2] * 6, "k": [1.8] * 6,
            "f": [-57.4] * 6, "pose": {"x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0},
            "cond": 150.0, "warnings": [], "loop": {"period_ms": 10.0, "jitter_ms_p99": 0.2, "overruns": 0},
            "run_id": "r", "halt_reason": None, "margins": [[178.2, 208.4]] * 6, "pose_cmd": None, "cycle": 7}


def test_mailbox_keeps_only_the_latest_frame():
    """property: put() replaces an untaken frame; get() returns the newest one."""
    async def scenario():
        box = Mailbox()
        for k in range(5):
            box.put(f"frame {k}")
        assert await box.get() == "frame 4" and box.skipped == 4
        box.put("frame 5")
        assert await box.get() == "frame 5"
        waiting = asyncio.create_task(box.get())
        await asyncio.sleep(0.01)
        assert not waiting.done()
        box.put("frame 6")
        assert await asyncio.wait_for(waiting, 1) == "frame 6"
    asyncio.run(scenario())


@pytest.mark.timing
def test_hub_rate_is_kept_while_one_client_is_stuck():
    """A client that never takes its frames does not delay the hub or a reading client."""
    async def scenario():
        snapshots = 0

        def snapshot():
            nonlocal snapshots
            snapshots += 1
            return {**SNAPSHOT, "cycle": snapshots}

        hub = TelemetryHub(snapshot, hz=50.0)
        stuck = hub.subscribe()  # never read
        reader = hub.subscribe()
        task = asyncio.create_task(hub.run())
        got = []
        with NoiseProbe() as probe:
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                got.append(json.loads(await asyncio.wait_for(reader.get(), 1)))
            task.cancel()
            elapsed = time.monotonic() - t0
        # 50 Hz less a fifth of slack, over the time the host let this process run (the probe's
        # summed lateness is what it took away); the absolute rate is bench_stream.py's to print.
        ran = max(elapsed - probe.stolen, 0.5)
        assert len(got) / ran >= 40, f"{len(got)} frames in {elapsed:.2f} s; {probe.summary()}"
        cycles = [f["cycle"] for f in got]
        assert cycles == sorted(cycles) and len(set(cycles)) == len(cycles)
        assert stuck.skipped >= len(got) - 2  # the stuck one holds one frame, skipped the rest
        assert json.loads(await stuck.get())["cycle"] >= cycles[-1]  # and it is the newest
    asyncio.run(scenario())


def test_frame_model_is_the_api_shape():
    """docs/API.md Websocket frame: exactly these fields, JSON-safe (non-finite numbers → null)."""
    frame = json.loads(TelemetryFrame.model_validate({**SNAPSHOT, "cond": float("inf"), "payload": {}}).model_dump_json())
    assert {"t", "state", "xi", "r", "u", "k", "f", "pose", "cond", "warnings", "loop"} <= set(frame)
    assert set(frame["loop"]) == {"period_ms", "jitter_ms_p99", "overruns"}
    assert frame["cond"] is None and "payload" not in frame


def _stuck_client(port: int) -> socket.socket:
    """A websocket client that completes the handshake and then never reads, with a tiny
    receive buffer so that the server's sends back up quickly."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET /ws/telemetry HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    reply = b""
    while b"\r\n\r\n" not in reply:
        reply += sock.recv(1)
    assert reply.startswith(b"HTTP/1.1 101")
    return sock


@pytest.mark.slow
def test_stuck_and_slow_clients_do_not_delay_the_others_or_the_loop(start_console):
    console = start_console("--plant", "ideal", "--no-viewer", "--telemetry-hz", "100")
    stuck = [_stuck_client(console.port) for _ in range(3)]
    try:
        # close_timeout: the slow client's unread backlog would delay its closing handshake.
        with connect(console.ws_url, close_timeout=0.5) as slow, connect(console.ws_url) as fast:
            first = json.loads(fast.recv(timeout=5))
            frames = []
            t0 = time.monotonic()
            next_slow = t0
            while time.monotonic() - t0 < 3.0:
                frames.append(json.loads(fast.recv(timeout=2)))
                if time.monotonic() >= next_slow:  # the slow client reads twice a second
                    slow.recv(timeout=2)
                    next_slow += 0.5
            elapsed = time.monotonic() - t0
        # Blocked behind the stuck clients, the reader would get next to nothing; the margin
        # (half the configured rate) leaves room for a loaded machine. The loop's own jitter
        # beside such clients is measured by bench/bench_server_load.py.
        rate = len(frames) / elapsed
        assert rate >= 50, f"{rate:.1f} frames/s at --telemetry-hz 100"
        cycles = [f["cycle"] for f in frames]
        assert cycles == sorted(cycles) and cycles[-1] > first["cycle"]
        # Nor do stuck clients hold up a shutdown (Ctrl-C): the server ends cleanly.
        t0 = time.monotonic()
        assert console.stop() == 0
        assert time.monotonic() - t0 < 15
    finally:
        for sock in stuck:
            sock.close()


def test_frame_shape_from_a_real_server(shared_console):
    with connect(shared_console.ws_url) as ws:
        frames = [json.loads(ws.recv(timeout=5)) for _ in range(10)]
    for frame in frames:
        TelemetryFrame.model_validate(frame)
        assert frame["state"] == "idle" and frame["u"] == [0.0] * 6
        assert len(frame["xi"]) == 6 and set(frame["pose"]) == {"x", "y", "z", "alpha", "beta", "gamma"}


def test_bad_websocket_messages_are_ignored(shared_console):
    """Only {"type": "halt"} halts; anything else (malformed, NaN, other types) is ignored and
    the stream goes on."""
    with connect(shared_console.ws_url) as ws:
        ws.recv(timeout=5)
        for text in ("not json", '{"type": "halt!"}', '{"type": NaN}', "[]", '{"kind": "halt"}'):
            ws.send(text)
        ws.send(b"\x00\xff")
        frames = [json.loads(ws.recv(timeout=5)) for _ in range(10)]   # the stream goes on, at its rate
    assert [f["state"] for f in frames] == ["idle"] * 10
    with shared_console.client() as c:
        assert c.get("/api/state").json()["state"] == "idle"
