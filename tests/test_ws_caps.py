"""Bounded cost of the websocket: at most --max-ws-clients telemetry clients (one more is told
why and closed), and a client that never reads is dropped within a few seconds with its socket
released on the server (no connection of the console left to it), while the others keep their
frames; connections beyond --max-connections are answered 503."""
from __future__ import annotations

import asyncio
import socket
import time

import httpx
import pytest
import websockets
from support.wait import hold_for, wait_until

DROP_WITHIN_S = 15.0  # ping period + pong timeout (5 s) with generous room for a loaded machine


def _handshake(port: int, rcvbuf: int = 4096) -> socket.socket:
    """A websocket client by hand that completes the handshake and then never reads."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)  # fills at once
    sock.connect(("127.0.0.1", port))
    sock.sendall((f"GET /ws/telemetry HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                  "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                  "Sec-WebSocket-Version: 13\r\n\r\n").encode())
    answer = b""
    while b"\r\n\r\n" not in answer:
        answer += sock.recv(1)
    assert answer.startswith(b"HTTP/1.1 101"), answer
    return sock


def _server_sockets_to(port: int, client_port: int) -> list[str]:
    """TCP sockets of this machine from the console's port to ``client_port`` (any state but
    TIME_WAIT, which holds no buffers), from /proc/net/tcp."""
    found = []
    for line in open("/proc/net/tcp").read().splitlines()[1:]:
        fields = line.split()
        local, remote, state = fields[1], fields[2], fields[3]
        if int(local.split(":")[1], 16) == port and int(remote.split(":")[1], 16) == client_port and state != "06":
            found.append(line)
    return found


def test_clients_beyond_the_cap_are_refused_with_the_reason(start_console):
    c = start_console("--plant", "ideal", "--no-viewer", "--max-ws-clients", "3")

    async def scenario():
        clients = [await websockets.connect(c.ws_url, open_timeout=10) for _ in range(3)]
        for ws in clients:
            assert '"state"' in await asyncio.wait_for(ws.recv(), 10)
        extra = await websockets.connect(c.ws_url, open_timeout=10)
        with pytest.raises(websockets.ConnectionClosed) as closed:
            await asyncio.wait_for(extra.recv(), 10)
        assert closed.value.rcvd.code == 1013
        assert "too many telemetry clients" in closed.value.rcvd.reason and "3" in closed.value.rcvd.reason
        await clients[0].close()
        deadline = time.monotonic() + 10
        while True:   # a place is free again, once the server has seen the close
            again = await websockets.connect(c.ws_url, open_timeout=10)
            try:
                assert '"state"' in await asyncio.wait_for(again.recv(), 10)
                break
            except websockets.ConnectionClosed as exc:
                assert exc.rcvd is not None and exc.rcvd.code == 1013 and time.monotonic() < deadline, "no place free after a client left"
                await asyncio.sleep(0.05)
        for ws in (again, *clients[1:]):
            assert '"state"' in await asyncio.wait_for(ws.recv(), 10)
            await ws.close()

    asyncio.run(scenario())
    with c.client() as client:
        refused = client.get("/api/events", params={"kind": "refused"}).json()
    assert any("too many telemetry clients" in e["message"] and e["source"] == "ws" for e in refused)


def test_a_client_that_never_reads_is_dropped_and_its_socket_released(start_console):
    c = start_console("--plant", "ideal", "--no-viewer", "--max-ws-clients", "2", "--telemetry-hz", "100")
    stuck = _handshake(c.port)
    stuck_port = stuck.getsockname()[1]

    async def reader_meanwhile() -> tuple[int, float]:
        async with websockets.connect(c.ws_url, open_timeout=10) as ws:
            t0 = time.monotonic()
            frames = 0
            while _server_sockets_to(c.port, stuck_port):
                await asyncio.wait_for(ws.recv(), 10)
                frames += 1
                assert time.monotonic() - t0 < DROP_WITHIN_S, "the stuck client is still connected"
            dropped_after = time.monotonic() - t0
            # The cap counts it no more: another client gets its place.
            async with websockets.connect(c.ws_url, open_timeout=10) as other:
                assert '"state"' in await asyncio.wait_for(other.recv(), 10)
            return frames, dropped_after

    try:
        frames, dropped_after = asyncio.run(reader_meanwhile())
    finally:
        stuck.close()
    assert frames > 0
    print(f"never-reading client dropped after {dropped_after:.1f} s; the reader got {frames} frames meanwhile")


def test_connections_beyond_the_cap_get_503_until_some_close(start_console):
    """Connections with a request in progress (a body still on its way) fill the port: beyond them
    503. Idle ones do not (server/api/http_guard.py): the oldest is closed to make room."""
    c = start_console("--plant", "ideal", "--no-viewer", "--max-connections", "16")
    idle = [socket.create_connection(("127.0.0.1", c.port), timeout=10) for _ in range(16)]
    try:
        with httpx.Client(base_url=c.url, timeout=10) as client:   # one connection, kept alive
            hold_for(lambda: client.get("/api/health").status_code == 200, 0.5,
                     what="the console serving with 16 idle connections open")
    finally:
        for sock in idle:
            sock.close()
    busy = []
    for _ in range(16):
        sock = socket.create_connection(("127.0.0.1", c.port), timeout=10)
        sock.sendall(b"POST /api/trajectories HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                     b"Authorization: Bearer " + c.token.encode() + b"\r\nContent-Length: 200000\r\n\r\n{")
        busy.append(sock)
    try:
        wait_until(lambda: httpx.get(c.url + "/api/health", timeout=10).status_code == 503, timeout=10,
                   what="503 with 16 requests in progress")
    finally:
        for sock in busy:
            sock.close()
    deadline = time.monotonic() + 10
    while httpx.get(c.url + "/api/health", timeout=10).status_code != 200:
        assert time.monotonic() < deadline, "the console did not serve again after the connections closed"
        time.sleep(0.1)
