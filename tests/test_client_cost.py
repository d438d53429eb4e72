"""Bounded cost per client on the main port: unfinished request heads (slowloris) neither hold the
port nor keep halts from being answered; a client's connections are bounded; a bad limit is refused.

Source: the console's requirements ("request-head timeout and a connection limit per client on
the main port"; "anyone may halt").
"""
from __future__ import annotations

import socket
import subprocess
import sys
import time

import httpx
import pytest

PARTIAL_HEAD = b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: "


def _open_partial_heads(port: int, n: int) -> list[socket.socket]:
    socks = []
    for _ in range(n):
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
        s.sendall(PARTIAL_HEAD)
        socks.append(s)
    return socks


def _closed_by_server(s: socket.socket, timeout: float) -> bool:
    """Whether the server closes `s` (EOF or reset) within `timeout` s."""
    s.settimeout(timeout)
    try:
        return s.recv(4096) == b""
    except ConnectionResetError:
        return True
    except socket.timeout:
        return False


def _halt(port: int) -> tuple[float, int]:
    t0 = time.perf_counter()
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5.0) as c:   # a new connection each time
        r = c.post("/api/halt")
    return time.perf_counter() - t0, r.status_code


@pytest.fixture
def console(start_console):
    return start_console("--plant", "ideal", "--no-viewer")


def test_halts_are_answered_while_300_request_heads_stay_unfinished(console):
    socks = _open_partial_heads(console.port, 300)
    try:
        times = []
        for _ in range(20):
            elapsed, status = _halt(console.port)
            assert status == 200, f"halt answered {status} with 300 unfinished heads open"
            times.append(elapsed)
        assert max(times) < 1.0, f"slowest halt {max(times):.3f} s"
        with console.client(auth=False) as c:
            assert c.get("/api/state").json()["state"] == "halted"
    finally:
        for s in socks:
            s.close()


def test_an_unfinished_head_is_closed_after_the_head_timeout(start_console):
    console = start_console("--plant", "ideal", "--no-viewer", "--head-timeout", "1")
    with socket.create_connection(("127.0.0.1", console.port), timeout=5) as s:
        s.sendall(PARTIAL_HEAD)
        t0 = time.monotonic()
        assert _closed_by_server(s, 6.0), "an unfinished head was kept open"
        assert time.monotonic() - t0 < 5.0


def test_a_head_trickled_byte_by_byte_is_closed_all_the_same(start_console):
    """The timeout counts from the head's start, not from its last byte."""
    console = start_console("--plant", "ideal", "--no-viewer", "--head-timeout", "1")
    with socket.create_connection(("127.0.0.1", console.port), timeout=5) as s:
        s.sendall(b"GET /api/state HTTP/1.1\r\n")
        deadline = time.monotonic() + 6.0
        closed = False
        while time.monotonic() < deadline and not closed:
            try:
                s.sendall(b"X")
            except (BrokenPipeError, ConnectionResetError):
                closed = True
                break
            closed = _closed_by_server(s, 0.3)
        assert closed, "a head trickled one byte per 0.3 s was kept open for 6 s"


def test_a_kept_alive_connection_with_an_unfinished_next_head_is_closed(start_console):
    console = start_console("--plant", "ideal", "--no-viewer", "--head-timeout", "1")
    with socket.create_connection(("127.0.0.1", console.port), timeout=5) as s:
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        answer = b""
        while b"\r\n\r\n" not in answer:
            chunk = s.recv(4096)
            assert chunk
            answer += chunk
        assert answer.startswith(b"HTTP/1.1 200"), answer
        time.sleep(0.2)  # read what is left of the answer, then start the next head and stall
        s.setblocking(False)
        try:
            s.recv(65536)
        except BlockingIOError:
            pass
        s.setblocking(True)
        s.sendall(PARTIAL_HEAD)
        assert _closed_by_server(s, 6.0)


def test_a_client_holds_a_bounded_number_of_idle_connections(start_console):
    console = start_console("--plant", "ideal", "--no-viewer", "--max-connections-per-client", "8")
    socks = _open_partial_heads(console.port, 20)
    try:
        # the oldest idle ones are closed to make room for the newer ones
        assert _closed_by_server(socks[0], 5.0)
        deadline = time.monotonic() + 5.0
        open_ = [s for s in socks]
        while time.monotonic() < deadline:
            open_ = [s for s in open_ if not _closed_by_server(s, 0.01)]
            if len(open_) <= 8:
                break
        assert len(open_) <= 8, f"{len(open_)} connections of one client kept open, limit 8"
        elapsed, status = _halt(console.port)
        assert status == 200 and elapsed < 1.0
    finally:
        for s in socks:
            s.close()


@pytest.mark.parametrize("option, value, field", [
    ("--head-timeout", "0", "head_timeout_s"),
    ("--head-timeout", "nan", "head_timeout_s"),
    ("--max-connections-per-client", "1", "max_connections_per_client"),
    ("--max-connections-per-client", "100000", "max_connections_per_client"),
])
def test_a_bad_limit_is_refused_at_start(tmp_path, option, value, field):
    r = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--port", "0", "--no-viewer",
                        "--data", str(tmp_path / "data"), option, value],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert field in r.stderr, r.stderr
    assert not (tmp_path / "data" / "console.sqlite3").exists()
