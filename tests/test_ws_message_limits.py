"""Bounded cost per websocket client: every websocket bounds its messages before parsing them
(/ws/telemetry and /ws/stream 4 KiB, the 3D view 64 KiB; a longer message closes the connection
with 1009 after its frame header, its payload never read), and 16 MB messages sent by
unauthenticated clients leave the main port's halt answering at once and the telemetry flowing.

Through a real console (3D view on) and real websocket clients on loopback. The halt latency is
a functional claim with a generous bound; bench/bench_ws_flood.py gives the figures."""
from __future__ import annotations

import json
import multiprocessing as mp
import threading
import time
import urllib.parse

import httpx
import numpy as np
import pytest
import viser
import websockets.sync.client as ws_client
from websockets.exceptions import ConnectionClosed

from server.viewer.viser_compat import VISER_MAX_MESSAGE_BYTES
from server.api.ws_transport import MAX_MESSAGE_BYTES

#: A halt answered within this on the main port while 16 MB messages arrive (generous: a shared
#: 2-core machine; the figures in bench/bench_ws_flood.py are a few ms).
HALT_P99_BOUND_S = 0.25
BIG = 16 * 1024 * 1024


@pytest.fixture(scope="module")
def flood_console(tmp_path_factory):
    from support.console import Console
    import secrets
    base = tmp_path_factory.mktemp("ws-limits-console")
    c = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "ideal"], base / "console.log")
    with c.client() as http:
        url = http.get("/api/viewer").json()["url"]
    c.viser_port = urllib.parse.urlsplit(url).port if url else None
    yield c
    c.stop()


#: How a client sees the refusal of a message far over the bound: the close frame 1009, or, when
#: the server resets the socket while the client is still sending (the unread rest of the
#: message discarded), the close frame lost with it: 1006. Either way the server closed it.
REFUSED_BIG = (1009, 1006)


def closed_with(ws, message: bytes | str, timeout: float = 10.0) -> int | None:
    """Send one message; the close code the server answers with (None: still open)."""
    try:
        ws.send(message)
    except ConnectionClosed:
        pass
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            ws.recv(timeout=0.5)
        except TimeoutError:
            continue
        except ConnectionClosed:
            break
    return ws.close_code if ws.close_code is not None else (ws.protocol.close_rcvd.code
                                                          if ws.protocol.close_rcvd else None)


@pytest.mark.parametrize("path", ["/ws/telemetry", "/ws/stream"])
def test_each_console_websocket_bounds_its_messages(flood_console, path):
    limit = MAX_MESSAGE_BYTES[path]
    url = flood_console.url.replace("http", "ws") + path
    with ws_client.connect(url, open_timeout=10, max_size=None) as ws:
        if path == "/ws/stream":
            ws.send(json.dumps({"token": flood_console.token}))
        # At the bound: accepted (not a halt, not a target: answered or ignored, still open).
        ws.send("x" * limit)
        time.sleep(0.3)
        assert ws.close_code is None
    with ws_client.connect(url, open_timeout=10, max_size=None) as ws:
        assert closed_with(ws, "x" * (limit + 1)) == 1009
    with ws_client.connect(url, open_timeout=10, max_size=None) as ws:
        assert closed_with(ws, b"\0" * BIG) in REFUSED_BIG
    assert httpx.get(flood_console.url + "/api/health", timeout=5).status_code == 200


def test_the_3d_views_websocket_bounds_its_messages(flood_console):
    assert flood_console.viser_port, "the 3D view did not start"
    url = f"ws://127.0.0.1:{flood_console.viser_port}"
    origin = {"Origin": f"http://127.0.0.1:{flood_console.viser_port}"}
    with ws_client.connect(url, subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10, max_size=None,
                           additional_headers=origin) as ws:
        assert closed_with(ws, b"\0" * (VISER_MAX_MESSAGE_BYTES + 1)) == 1009
    with ws_client.connect(url, subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10, max_size=None,
                           additional_headers=origin) as ws:
        assert closed_with(ws, b"\0" * BIG) in REFUSED_BIG


def _flood_client(url: str, connect: dict, stop, sent, closed) -> None:
    payload = b"\0" * BIG
    while not stop.is_set():
        try:
            with ws_client.connect(url, open_timeout=5, max_size=None, **connect) as ws:
                code = closed_with(ws, payload, timeout=5)
                with sent.get_lock():
                    sent.value += 1
                if code in REFUSED_BIG:
                    with closed.get_lock():
                        closed.value += 1
        except Exception:
            time.sleep(0.01)


def _flood_process(url: str, clients: int, connect: dict, stop, sent, closed) -> None:
    import logging
    logging.getLogger("websockets").setLevel(logging.CRITICAL)   # the resets are expected
    threads = [threading.Thread(target=_flood_client, args=(url, connect, stop, sent, closed), daemon=True)
               for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


class Flood:
    """Clients with no token sending 16 MB messages to one websocket URL, reconnecting, until
    stopped: in a process of their own (the halt timing of this process is not theirs to share)."""

    def __init__(self, url: str, clients: int, **connect):
        ctx = mp.get_context("spawn")
        self._stop = ctx.Event()
        self._sent, self._closed = ctx.Value("i", 0), ctx.Value("i", 0)
        self._proc = ctx.Process(target=_flood_process, args=(url, clients, connect, self._stop, self._sent,
                                                               self._closed), daemon=True)

    @property
    def sent(self) -> int:
        return self._sent.value

    @property
    def closed(self) -> int:
        return self._closed.value

    def __enter__(self) -> "Flood":
        self._proc.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._proc.join(15)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5)


def halt_round_trips(console, n: int) -> list[float]:
    out = []
    with httpx.Client(base_url=console.url, timeout=10) as c:
        for _ in range(n):
            t0 = time.perf_counter()
            r = c.post("/api/halt")
            out.append(time.perf_counter() - t0)
            assert r.status_code == 200, r.text
            time.sleep(0.05)
    return out


def test_16_mb_messages_leave_the_main_port_halt_answering(flood_console):
    """Four clients with no token sending 16 MB messages on /ws/telemetry and on the 3D view's
    port, for the whole measurement: the main port's halt answers quickly, every 16 MB message
    is refused with 1009, and an honest telemetry client keeps its frames."""
    with flood_console.client() as c:
        if c.get("/api/state").json()["state"] == "halted":
            c.post("/api/halt/reset")
    quiet = halt_round_trips(flood_console, 20)
    view = f"ws://127.0.0.1:{flood_console.viser_port}"
    frames = []
    stop = threading.Event()

    def watch():
        with ws_client.connect(flood_console.ws_url, open_timeout=10) as tel:
            while not stop.is_set():
                try:
                    frames.append((time.monotonic(), json.loads(tel.recv(timeout=2))))
                except TimeoutError:
                    continue

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    with Flood(flood_console.ws_url, 2) as tel_flood, Flood(view, 2, subprotocols=[f"viser-v{viser.__version__}"],
                                                      additional_headers={"Origin": view.replace("ws", "http")}) \
            as view_flood:
        deadline = time.monotonic() + 60
        while tel_flood.sent < 2 or view_flood.sent < 2:   # both floods under way
            assert time.monotonic() < deadline, (tel_flood.sent, view_flood.sent)
            time.sleep(0.05)
        before = (tel_flood.sent, view_flood.sent)
        t0 = time.monotonic()
        loaded = halt_round_trips(flood_console, 100)
        t1 = time.monotonic()
        during = (tel_flood.sent - before[0], view_flood.sent - before[1])
    stop.set()
    watcher.join(5)
    p50, p99 = (float(np.percentile(loaded, q)) for q in (50, 99))
    rate = sum(1 for t, _ in frames if t0 <= t <= t1) / (t1 - t0)
    print(f"\nhalt round trip, main port: quiet p50 {np.median(quiet) * 1e3:.1f} ms; under 16 MB messages "
          f"p50 {p50 * 1e3:.1f} / p99 {p99 * 1e3:.1f} / max {max(loaded) * 1e3:.1f} ms; "
          f"{during[0]} telemetry and {during[1]} 3D-view 16 MB messages during the {t1 - t0:.1f} s "
          f"({tel_flood.closed} / {view_flood.closed} closed by the server); telemetry {rate:.1f} frames/s")
    assert during[0] >= 4 and during[1] >= 4, during
    assert tel_flood.closed == tel_flood.sent and view_flood.closed == view_flood.sent
    assert p99 <= HALT_P99_BOUND_S, loaded
    assert rate >= 5.0, rate
