"""The halt port (server/halt/port.py): a listener process of its own answers POST /api/halt
whatever the console's main server is doing, and the halt reaches the loop within the cycle.

Two parts, both on loopback:
- the listener alone, supervised by a `HaltPort` in this process in front of a stand-in loop (a
  loop without a shared halt channel: the server passes each halt on): its HTTP, its bounds
  (slow, huge, malformed, many clients) and its supervision (killed, stopped, stopped for good);
- a real `stewart-console serve`: halts through the port idle, during a 100k-sample upload, with
  the loop process stopped (SIGSTOP) 2.5 s, with a 6 MB body, with 20 slowloris connections open,
  after the listener was SIGKILLed; during a run; after the loop process was replaced; the
  dashboard's configuration, the health and the journal; `stewart-console halt`.

Each halt is timed from the client: the answers' median must be within HALT_ANSWER_S and their
p99 within it plus the host's worst scheduling lateness measured meanwhile (support/timing.py;
the bench, bench/bench_halt.py, holds the 20 ms p99 target).
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from support import REPO
from support.console import Console
from support.runs import csv_trajectory, loop_pid, running_frame_after
from support.timing import HALT_ANSWER_S, assert_latencies, measuring_priority, within
from support.wait import hold_for, wait_until

from server.halt import port as hp
REASON = "operator halt (halt port)"


# ---------------------------------------------------------------- the listener alone
class StandInLoop:
    """A loop with only ``halt`` and no shared channel to post to (as an in-thread loop)."""

    def __init__(self) -> None:
        self.halts: list[tuple[float, str]] = []
        self.event = threading.Event()

    pid = 0
    failure = None

    def halt(self, reason: str = "operator halt") -> None:
        self.halts.append((time.monotonic(), reason))
        self.event.set()

    def halt_handles(self) -> None:
        return None

    def wait_halts(self, n: int, timeout: float = 5.0) -> None:
        """Until the server has taken n halts from the listener (journaled each; halts taken in
        one look are passed on to the loop as one)."""
        deadline = time.monotonic() + timeout
        while len([e for e in self.journal.events if e[0] == "command"]) < n or not self.halts:
            assert time.monotonic() < deadline, f"{len(self.halts)} halts passed on, expected {n}"
            time.sleep(0.005)


class StandInJournal:
    def __init__(self) -> None:
        self.events: list[tuple[str, str, str, dict]] = []

    def record(self, kind, source, message, data=None, **_):
        self.events.append((kind, source, message, data or {}))


ORIGIN = "http://127.0.0.1:8000"


@pytest.fixture
def port():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)
    loop, journal = StandInLoop(), StandInJournal()
    loop.journal = journal
    halt_port = hp.HaltPort(sock, loop, journal=journal, origins=(ORIGIN,))
    halt_port.start()
    halt_port.loop_, halt_port.journal_ = loop, journal
    try:
        yield halt_port
    finally:
        halt_port.stop()


def raw(halt_port, data: bytes, timeout: float = 5.0, read_until_close: bool = True) -> bytes:
    with socket.create_connection(("127.0.0.1", halt_port.port), timeout=timeout) as s:
        s.sendall(data)
        out = b""
        while True:
            chunk = s.recv(65536)
            if not chunk:
                return out
            out += chunk
            if not read_until_close and b"\r\n\r\n" in out:
                return out


def test_halt_answers_and_is_passed_on(port):
    """POST /api/halt (and /halt, with a query) answers 200 {"state": "halted"} as the main
    endpoint does; each halt reaches the loop and the journal (source "halt port")."""
    with httpx.Client(timeout=5) as c:
        for path in ("/api/halt", "/halt", "/api/halt?from=cli"):
            r = c.post(f"http://127.0.0.1:{port.port}{path}")
            assert r.status_code == 200 and r.json() == {"state": "halted"}, r.text
            assert r.headers["access-control-allow-origin"] == "*"
            assert r.headers["cache-control"] == "no-store"
    out = raw(port, b"POST http://127.0.0.1/api/halt HTTP/1.1\r\nConnection: close\r\n\r\n")  # proxy form
    assert out.startswith(b"HTTP/1.1 200"), out
    port.loop_.wait_halts(4)
    assert {reason for _, reason in port.loop_.halts} == {REASON}
    commands = [e for e in port.journal_.events if e[0] == "command"]
    assert len(commands) == 4 and all(e[1] == "halt port" for e in commands)
    assert commands[0][3]["to_loop"] == "through the server" and commands[0][3]["client"].startswith("127.0.0.1:")
    status = port.status()
    assert status["state"] == "listening" and status["halts"] == 4 and status["pid"] > 0
    assert status["url"] == f"http://127.0.0.1:{port.port}/api/halt"


def test_keep_alive_pipelining_and_cors(port):
    """Several halts on one kept-alive connection, two pipelined in one packet; the console's
    origin is named in the CORS answer, any other gets "*"; a preflight is answered."""
    with socket.create_connection(("127.0.0.1", port.port), timeout=5) as s:
        req = f"POST /api/halt HTTP/1.1\r\nHost: x\r\nOrigin: {ORIGIN}\r\nContent-Length: 0\r\n\r\n".encode()
        s.sendall(req * 2)
        out = b""
        while out.count(b'{"state":"halted"}') < 2:
            chunk = s.recv(4096)
            assert chunk, out
            out += chunk
        assert out.count(b"HTTP/1.1 200 OK") == 2
        assert f"Access-Control-Allow-Origin: {ORIGIN}".encode() in out
        assert b"Connection: keep-alive" in out
        s.sendall(b"POST /halt HTTP/1.1\r\nOrigin: http://elsewhere.example\r\n\r\n")
        out = s.recv(4096)
        assert out.startswith(b"HTTP/1.1 200") and b"Access-Control-Allow-Origin: *" in out
    pre = raw(port, b"OPTIONS /api/halt HTTP/1.1\r\nOrigin: http://elsewhere.example\r\n"
                    b"Access-Control-Request-Method: POST\r\nAccess-Control-Request-Headers: content-type\r\n"
                    b"Connection: close\r\n\r\n")
    assert pre.startswith(b"HTTP/1.1 204") and b"Access-Control-Allow-Methods: POST, OPTIONS" in pre
    assert b"Access-Control-Allow-Headers: content-type" in pre
    sneaky = raw(port, b"OPTIONS /api/halt HTTP/1.1\r\nAccess-Control-Request-Headers: x\rSet-Cookie: a=b\r\n"
                       b"Connection: close\r\n\r\n")
    assert sneaky.startswith(b"HTTP/1.1 204") and b"Set-Cookie" not in sneaky  # no header is echoed raw
    port.loop_.wait_halts(3)
    hold_for(lambda: port.status()["halts"] == 3, 0.1, what="three halts: the preflight must not halt")


@pytest.mark.parametrize("request_bytes, status", [
    (b"GET /api/halt HTTP/1.1\r\nConnection: close\r\n\r\n", b"405"),
    (b"POST /api/halt/reset HTTP/1.1\r\nConnection: close\r\n\r\n", b"404"),
    (b"POST /api/halting HTTP/1.1\r\nConnection: close\r\n\r\n", b"404"),
    (b"GET / HTTP/1.1\r\nConnection: close\r\n\r\n", b"404"),
    (b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03\r\n\r\n", b"400"),
    (b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n", b"505"),
    (b"POST /api/halt HTTP/2.0\r\n\r\n", b"505"),
    (b"POST /api/halt\r\n\r\n", b"400"),
    (b"POST  /api/halt HTTP/1.1\r\n\r\n", b"400"),
    (b"GET /" + b"a" * 9000 + b" HTTP/1.1\r\n\r\n", (b"400", b"431")),
    (b"GET / HTTP/1.1\r\n" + b"X-Pad: " + b"a" * 9000 + b"\r\n\r\n", b"431"),
    (b"post /api/halt HTTP/1.1\r\nConnection: close\r\n\r\n", b"405"),
    (b"GET http://127.0.0.1/api/halt HTTP/1.1\r\nConnection: close\r\n\r\n", b"405"),
])
def test_what_is_not_a_halt_is_refused_and_does_not_halt(port, request_bytes, status):
    """Other methods, paths, protocols, malformed or oversized heads: a clear error in the
    console's error shape, nothing halts."""
    out = raw(port, request_bytes)
    assert out[9:12] in (status if isinstance(status, tuple) else (status,)), out[:200]
    body = json.loads(out.split(b"\r\n\r\n", 1)[1])
    assert body["message"] and body["errors"][0]["message"] == body["message"]
    hold_for(lambda: port.loop_.halts == [], 0.15, what="no halt")
    assert port.status()["halts"] == 0


def test_the_halt_is_posted_on_the_request_line(port):
    """A halt whose head never completes (the request line, then nothing) halts at once; the
    answer comes when the head timeout ends the connection. A head too large for the bound
    halts too, and is answered at once."""
    with socket.create_connection(("127.0.0.1", port.port), timeout=10) as s:
        t0 = time.monotonic()
        s.sendall(b"POST /api/halt HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
        port.loop_.wait_halts(1, timeout=1.0)
        assert port.loop_.halts[0][0] - t0 < 0.5
        out = b""
        while True:
            chunk = s.recv(4096)
            if not chunk:
                break
            out += chunk
        assert out.startswith(b"HTTP/1.1 200") and out.endswith(b'{"state":"halted"}'), out
        assert hp.HEAD_TIMEOUT_S - 0.2 < time.monotonic() - t0 < hp.HEAD_TIMEOUT_S + 2.0
    out = raw(port, b"POST /api/halt HTTP/1.1\r\nX-Pad: " + b"a" * 20000 + b"\r\n\r\n")
    assert out.startswith(b"HTTP/1.1 200") and b"Connection: close" in out
    port.loop_.wait_halts(2)


def test_a_big_body_is_not_waited_for(port):
    """6 MB bodies, announced or chunked: answered at once, the body discarded, not read into
    memory; a body announced and never sent does not hold the answer either."""
    big = b"x" * (6 * 1024 * 1024)
    with httpx.Client(timeout=10) as c:
        for content in (big, iter([big[:1 << 20]] * 6)):
            t0 = time.perf_counter()
            r = c.post(f"http://127.0.0.1:{port.port}/api/halt", content=content)
            assert r.status_code == 200 and r.json() == {"state": "halted"}
            assert time.perf_counter() - t0 < 2.0
    out = raw(port, b"POST /api/halt HTTP/1.1\r\nContent-Length: 6291456\r\n\r\n{", read_until_close=False)
    assert out.startswith(b"HTTP/1.1 200") and b"Connection: close" in out
    port.loop_.wait_halts(3)


def test_slow_and_many_clients_do_not_keep_a_halt_out(port, host_noise):
    """Slowloris connections (a byte of head now and then), more of them than the listener
    serves at once: each new halt is answered at once all the same."""
    conns = []
    try:
        for _ in range(hp.MAX_CONNECTIONS + 36):
            s = socket.create_connection(("127.0.0.1", port.port), timeout=5)
            s.sendall(b"GET /api/halt HTTP/1.1\r\nX-A: ")
            conns.append(s)
        times = []
        with measuring_priority(), httpx.Client(timeout=5) as c:
            for k in range(20):
                for s in conns[k::20]:
                    with contextlib.suppress(OSError):
                        s.send(b"a")
                t0 = time.perf_counter()
                r = c.post(f"http://127.0.0.1:{port.port}/api/halt")
                times.append(time.perf_counter() - t0)
                assert r.status_code == 200
                time.sleep(0.02)
        assert_latencies(times, HALT_ANSWER_S, host_noise, "halt answer with slow clients")
    finally:
        for s in conns:
            s.close()
    port.loop_.wait_halts(20)


def test_a_killed_or_stopped_listener_is_replaced(port, host_noise):
    """SIGKILL of the listener: a new one serves within a second, the death is journaled and
    shown in the status; a halt sent meanwhile waits in the socket's backlog and is answered.
    SIGSTOP: after STALE_AFTER_S the stuck one is replaced too."""
    pid = port.status()["pid"]
    os.kill(pid, signal.SIGKILL)
    t0 = time.monotonic()
    with httpx.Client(timeout=10) as c:
        r = c.post(f"http://127.0.0.1:{port.port}/api/halt")  # queued until the new listener takes it
        assert r.status_code == 200
        assert time.monotonic() - t0 < 5.0
        deadline = time.monotonic() + 5
        while port.status()["restarts"] < 1:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        status = port.status()
        assert status["pid"] not in (None, pid) and status["restarts"] == 1 and status["state"] == "listening"
        assert re.fullmatch(rf"the halt port listener process {pid} died \(exit -9\); starting a new one",
                            status["last_failure"]), status
        kinds = [(e[0], e[1]) for e in port.journal_.events]
        assert ("warning", "halt port") in kinds and ("state", "halt port") in kinds

        stuck = status["pid"]
        os.kill(stuck, signal.SIGSTOP)
        try:
            deadline = time.monotonic() + hp.STALE_AFTER_S + 5
            while port.status()["pid"] in (stuck, None):
                assert time.monotonic() < deadline, "the stopped listener was not replaced"
                time.sleep(0.05)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.kill(stuck, signal.SIGCONT)
        assert "stopped answering" in port.status()["last_failure"]
        t0 = time.perf_counter()
        assert c.post(f"http://127.0.0.1:{port.port}/api/halt").status_code == 200
        assert within(time.perf_counter() - t0, HALT_ANSWER_S * 4, host_noise)
    port.loop_.wait_halts(2)


def test_the_listener_imports_only_the_standard_library():
    """The listener process must not wait for (or be broken by) numpy, pydantic or the web stack."""
    code = ("import sys, server.halt.port; bad = sorted({m.split('.')[0] for m in sys.modules} & "
            "{'numpy', 'pydantic', 'fastapi', 'starlette', 'uvicorn', 'control_core', 'httpx'}); print(bad)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


# ---------------------------------------------------------------- a real console
def halt_url(halt_port_console: Console) -> str:
    url = httpx.get(halt_port_console.url + "/api/config", timeout=10).json()["halt_url"]
    assert url and url.startswith("http://127.0.0.1:") and url.endswith("/api/halt"), url
    return url


def newest_port_command(anon: httpx.Client, after_id: int = 0) -> dict | None:
    """The newest halt-port command in the journal with an id above `after_id`, or None."""
    return next((e for e in anon.get("/api/events", params={"limit": 50}).json()
                 if e["source"] == "halt port" and e["kind"] == "command" and e["id"] > after_id), None)


def journaled_port_command(anon: httpx.Client, after_id: int) -> dict:
    """Wait for the journal's record of a halt-port command newer than `after_id`."""
    return wait_until(lambda: newest_port_command(anon, after_id), timeout=5,
                      what=f"a halt-port command journaled after event {after_id}")


def timed_port_halt(client: httpx.Client, url: str, **kwargs) -> float:
    t0 = time.perf_counter()
    r = client.post(url, **kwargs)
    elapsed = time.perf_counter() - t0
    assert r.status_code == 200 and r.json() == {"state": "halted"}, r.text
    return elapsed


def assert_halted(client: httpx.Client, reason: str | None = REASON) -> dict:
    state = client.get("/api/state").json()
    assert state["state"] == "halted", state
    if reason is not None:
        assert state["halt_reason"] == reason, state
    return state


def reset(client: httpx.Client) -> None:
    r = client.post("/api/halt/reset")
    assert r.status_code == 200, r.text


@pytest.fixture(scope="module")
def halt_port_console(tmp_path_factory):
    import secrets

    base = tmp_path_factory.mktemp("halt-port-console")
    c = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer"], base / "console.log")
    yield c
    c.stop()


@pytest.fixture
def clients(halt_port_console):
    with halt_port_console.client(auth=False) as anon, halt_port_console.client() as auth, httpx.Client(timeout=10) as port:
        yield anon, auth, port


def test_console_halt_port_idle(halt_port_console, clients, host_noise):
    """The console's halt port halts idle (reason "operator halt (halt port)"), answers at once,
    is named in /api/config and /api/health, and its halts are journaled with their source."""
    anon, auth, port = clients
    url = halt_url(halt_port_console)
    cfg = anon.get("/api/config").json()
    assert cfg["console"]["halt_port"] == int(url.split(":")[2].split("/")[0])
    health = anon.get("/api/health").json()
    assert health["status"] == "ok" and health["halt_port"]["state"] == "listening", health
    assert health["halt_port"]["url"] == url
    assert re.search(rf"halt port listening on {re.escape(url)} \(listener process \d+", halt_port_console.log())
    timed_port_halt(port, url)
    assert_halted(anon)
    reset(auth)
    halts = []
    with measuring_priority():
        for _ in range(40):
            halts.append(timed_port_halt(port, url))
            assert_halted(anon)
            reset(auth)
            time.sleep(0.01)
    assert_latencies(halts, HALT_ANSWER_S, host_noise, "halt answer")
    events = anon.get("/api/events", params={"limit": 200}).json()
    port_events = [e for e in events if e["source"] == "halt port"]
    assert any(e["kind"] == "halt" and e["message"] == f"halted: {REASON}" for e in port_events), port_events[:5]
    commands = [e for e in port_events if e["kind"] == "command"]
    assert commands and commands[0]["data"]["to_loop"] == "direct", commands[:2]


@pytest.mark.slow
def test_console_halt_port_during_a_100k_sample_upload(halt_port_console, clients, host_noise):
    """Halts through the port while a 100k-sample CSV is uploaded, parsed and checked: every one
    halts and is answered at once; the upload succeeds."""
    anon, auth, port = clients
    url = halt_url(halt_port_console)
    body = csv_trajectory(100_000).encode()
    uploads: list[httpx.Response] = []

    def upload() -> None:
        with halt_port_console.client(timeout=120) as c:
            uploads.append(c.post("/api/trajectories", content=body, headers={"Content-Type": "text/csv"}))

    halts: list[float] = []
    with measuring_priority():
        worker = threading.Thread(target=upload)
        worker.start()
        time.sleep(0.05)
        while worker.is_alive():
            halts.append(timed_port_halt(port, url))
            assert_halted(anon)
            reset(auth)
            time.sleep(0.01)
        worker.join()
    assert uploads[0].status_code == 201, uploads[0].text
    assert len(halts) >= 10, f"only {len(halts)} halts during the upload"
    assert_latencies(halts, HALT_ANSWER_S, host_noise, "halt answer")


@pytest.mark.slow
def _alive(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False


def test_console_halt_port_with_the_loop_process_stopped(halt_port_console, clients, host_noise):
    """The loop process stopped (SIGSTOP) 2.5 s: every halt through the port is answered at once
    and the console reads halted; the supervisor finds the stall; after the reset (a new loop
    process) the listener posts to the new loop directly."""
    anon, auth, port = clients
    url = halt_url(halt_port_console)
    timed_port_halt(port, url)
    reset(auth)
    pid = loop_pid(halt_port_console)
    listener = anon.get("/api/health").json()["halt_port"]["pid"]
    halts: list[float] = []
    os.kill(pid, signal.SIGSTOP)
    try:
        t_end = time.monotonic() + 2.5
        with measuring_priority():
            while time.monotonic() < t_end:
                halts.append(timed_port_halt(port, url))
                state = assert_halted(anon, reason=None)
                assert state["halt_reason"] == REASON or "stalled" in state["halt_reason"], state
                time.sleep(0.02)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    assert len(halts) >= 20
    assert_latencies(halts, HALT_ANSWER_S, host_noise, "halt answer")
    state = assert_halted(anon, reason=None)
    assert "stalled" in state["halt_reason"], state
    reset(auth)
    assert loop_pid(halt_port_console) != pid
    # The listener moves to the new loop process's channel (a new listener replaces the old).
    deadline = time.monotonic() + 30
    while anon.get("/api/health").json()["halt_port"]["pid"] == listener:
        assert time.monotonic() < deadline, "no listener on the new loop process"
        time.sleep(0.05)
    # The old listener answers what it is answering, then ends; until it has, it may still take a
    # connection (its halt then goes through the server: still a halt).
    while _alive(listener):
        assert time.monotonic() < deadline, f"the old listener {listener} did not end"
        time.sleep(0.05)
    seen = (newest_port_command(anon) or {"id": 0})["id"]
    timed_port_halt(port, url)
    assert_halted(anon)
    last = journaled_port_command(anon, seen)
    assert last["data"]["to_loop"] == "direct", last
    reset(auth)


@pytest.mark.slow
def test_console_halt_port_with_a_6_mb_body(halt_port_console, clients, host_noise):
    """6 MB bodies (over the main port's 5 MB limit), announced or chunked: each halts at once."""
    anon, auth, port = clients
    url = halt_url(halt_port_console)
    big = b"x" * (6 * 1024 * 1024)
    halts = []
    with measuring_priority():
        for k in range(16):
            content = big if k % 2 else iter([big[:1 << 20]] * 6)
            halts.append(timed_port_halt(port, url, content=content))
            assert_halted(anon)
            reset(auth)
    assert_latencies(halts, HALT_ANSWER_S, host_noise, "halt answer")


@pytest.mark.slow
def test_console_halt_port_with_20_slowloris_connections(halt_port_console, clients, host_noise):
    """20 connections dribbling their heads a byte at a time, held open throughout: each halt
    through the port is answered at once."""
    anon, auth, port = clients
    url = halt_url(halt_port_console)
    halt_port = int(url.split(":")[2].split("/")[0])
    slow = [socket.create_connection(("127.0.0.1", halt_port), timeout=5) for _ in range(20)]
    halts = []
    try:
        for s in slow:
            s.sendall(b"POST /api/halting HTTP/1.1\r\nX: ")
        with measuring_priority():
            for k in range(30):
                with contextlib.suppress(OSError):
                    slow[k % 20].send(b"z")
                halts.append(timed_port_halt(port, url))
                assert_halted(anon)
                reset(auth)
    finally:
        for s in slow:
            s.close()
    assert_latencies(halts, HALT_ANSWER_S, host_noise, "halt answer")


@pytest.mark.slow
def test_console_halt_port_after_its_listener_is_killed(halt_port_console, clients, host_noise):
    """SIGKILL of the listener: a new one serves (shown in /api/health, journaled) and halts at
    once."""
    anon, auth, port = clients
    url = halt_url(halt_port_console)
    before = anon.get("/api/health").json()["halt_port"]
    os.kill(before["pid"], signal.SIGKILL)
    deadline = time.monotonic() + 10
    while True:
        now = anon.get("/api/health").json()["halt_port"]
        if now["pid"] not in (None, before["pid"]) and now["state"] == "listening":
            break
        assert time.monotonic() < deadline, now
        time.sleep(0.02)
    assert now["restarts"] == before["restarts"] + 1
    assert f"process {before['pid']} died (exit -9)" in now["last_failure"]
    halts = []
    with measuring_priority():
        for _ in range(20):
            halts.append(timed_port_halt(port, url))
            assert_halted(anon)
            reset(auth)
    assert_latencies(halts, HALT_ANSWER_S, host_noise, "halt answer")
    events = anon.get("/api/events", params={"limit": 300}).json()
    texts = [(e["kind"], e["message"]) for e in events if e["source"] == "halt port"]
    assert ("warning", f"the halt port listener process {before['pid']} died (exit -9); starting a new one") in texts
    assert any(kind == "state" and "restarted" in msg for kind, msg in texts), texts[:10]


@pytest.mark.slow
def test_console_halt_port_halts_a_run(halt_port_console, clients):
    """A halt through the port during a run: the run ends halted with the port's reason, its log
    ends with the halt cycle, valves zero."""
    anon, auth, port = clients
    url = halt_url(halt_port_console)
    samples = [{"t": round(k * 0.1, 6), "x": 0, "y": 0, "z": 80 + 2 * math.sin(2 * math.pi * k * 0.1 / 10),
                "alpha": 0, "beta": 0, "gamma": 0} for k in range(301)]
    traj = auth.post("/api/trajectories", json={"name": "halt port run", "samples": samples})
    assert traj.status_code == 201, traj.text
    run = auth.post("/api/runs", json={"trajectory_id": traj.json()["id"], "controller": "computed_force"})
    assert run.status_code == 201, run.text
    run_id = run.json()["id"]
    halt_port_console.wait_state(("running",), timeout=60)
    running_frame_after(halt_port_console.ws_url, 0.3)
    timed_port_halt(port, url)
    halt_port_console.wait_run(run_id, ("halted",), timeout=10)
    assert_halted(anon)
    log = anon.get(f"/api/runs/{run_id}/log.csv").text.strip().splitlines()
    header, last, before = log[0].split(","), log[-1].split(","), log[-2].split(",")
    row = dict(zip(header, last))
    assert row["state"] == "halted" and all(float(row[f"u{i}_V"]) == 0.0 for i in range(1, 7)), row
    assert abs(float(row["t_s"]) - float(dict(zip(header, before))["t_s"]) - 0.01) < 1e-6
    reset(auth)


def test_cli_halt_uses_the_port_then_rest(halt_port_console, clients, tmp_path):
    """`stewart-console halt` halts through the halt port; with no port to answer, through the
    main port; with neither, it says so (exit 1)."""
    anon, auth, _ = clients
    url = halt_url(halt_port_console)
    halt_port = int(url.split(":")[2].split("/")[0])
    cmd = [sys.executable, "-m", "server.cli", "halt", "--port", str(halt_port_console.port)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run(cmd + ["--halt-port", str(halt_port)], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "halted: the console answered on its halt port" in out.stdout, out.stderr
    assert_halted(anon)
    reset(auth)
    with socket.socket() as unused:
        unused.bind(("127.0.0.1", 0))
        dead = unused.getsockname()[1]
    out = subprocess.run(cmd + ["--halt-port", str(dead)], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "on its main port" in out.stdout, out.stdout + out.stderr
    assert "no answer first from the halt port" in out.stderr
    assert_halted(anon, reason="operator halt (REST)")
    reset(auth)
    out = subprocess.run([sys.executable, "-m", "server.cli", "halt", "--port", str(dead), "--halt-port", "0",
                          "--timeout", "0.5"], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "HALT NOT CONFIRMED" in out.stderr, out.stderr


def test_halt_port_off_and_listener_ends_with_the_server(start_console, tmp_path):
    """--halt-port 0: no halt port (null in config and health). With one, a SIGKILLed server
    takes its listener with it (the listener's lifeline closes)."""
    off = start_console("--plant", "ideal", "--no-viewer", "--halt-port", "0", data_dir=tmp_path / "off")
    assert httpx.get(off.url + "/api/config").json()["halt_url"] is None
    assert httpx.get(off.url + "/api/health").json()["halt_port"] is None
    off.stop()
    on = start_console("--plant", "ideal", "--no-viewer", data_dir=tmp_path / "on")
    listener = httpx.get(on.url + "/api/health").json()["halt_port"]["pid"]
    on.kill()
    deadline = time.monotonic() + 10
    while Path(f"/proc/{listener}").exists() and "zombie" not in _proc_state(listener):
        assert time.monotonic() < deadline, "the listener outlived its server"
        time.sleep(0.05)


def _proc_state(pid: int) -> str:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("State:"):
                return line.lower()
    except OSError:
        return "gone"
    return ""


def test_serve_refuses_a_halt_port_in_use(start_console, tmp_path):
    """A halt port that cannot be bound: serve exits 2 naming it and the way out."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        with pytest.raises(RuntimeError, match=rf"cannot bind the halt port 127\.0\.0\.1:{port}.*--halt-port 0"):
            start_console("--plant", "ideal", "--no-viewer", "--halt-port", str(port), data_dir=tmp_path / "busy")


@pytest.mark.browser
def test_dashboard_halt_button_halts_with_the_main_server_stopped(halt_port_console, clients):
    """The dashboard's HALT with the console's server process stopped (SIGSTOP: its event loop,
    REST and websocket all silent): the halt port answers, the banner says halted, and the loop
    is halted by the port."""
    sync_api = pytest.importorskip("playwright.sync_api")
    chromium = "/usr/bin/chromium"
    if not os.access(chromium, os.X_OK):
        pytest.fail(f"Debian's Chromium is not at {chromium}")
    anon, auth, _ = clients
    if anon.get("/api/state").json()["state"] == "halted":
        reset(auth)
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox", "--disable-gpu",
                                                                     "--no-first-run", "--disable-sync"])
        try:
            page = browser.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(halt_port_console.url + "/")
            page.wait_for_function("window.stewartHalt && window.stewartHalt.haltUrl", timeout=20000)
            assert page.evaluate("window.stewartHalt.haltUrl") == halt_url(halt_port_console)
            page.wait_for_function("['idle', 'done'].includes(document.getElementById('banner').dataset.state)",
                                   timeout=20000)
            os.kill(halt_port_console.proc.pid, signal.SIGSTOP)
            try:
                t0 = time.monotonic()
                page.click("[data-testid=halt-btn]")
                page.wait_for_function("document.getElementById('banner').dataset.state === 'halted'", timeout=5000)
                elapsed = time.monotonic() - t0
                record = page.evaluate("window.stewartHalt.timings[window.stewartHalt.timings.length - 1]")
            finally:
                os.kill(halt_port_console.proc.pid, signal.SIGCONT)
            assert record["via"] == "halt port" and record["t_post"] - record["t_click"] < 1000, record
            assert elapsed < 2.0
            assert errors == [], errors
        finally:
            browser.close()
    assert_halted(anon)  # the port's halt came first (the REST and websocket ones were held up)
    reset(auth)


def test_the_default_halt_port_steps_aside(start_console, tmp_path):
    """The default halt port (the console's port + 1) taken, or the 3D view's: the halt port
    listens on a free one, says so, and /api/config names it."""
    busy = socket.socket()
    for _ in range(50):  # a free port whose next one is free too (then taken here)
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            base = probe.getsockname()[1]
        try:
            busy.bind(("127.0.0.1", base + 1))
            break
        except OSError:
            continue
    else:
        pytest.skip("no pair of free ports found")
    with busy:
        busy.listen(1)
        c = start_console("--plant", "ideal", "--no-viewer", "--port", str(base), data_dir=tmp_path / "taken")
        url = httpx.get(c.url + "/api/config").json()["halt_url"]
        assert url and not url.startswith(f"http://127.0.0.1:{base + 1}/"), url
        assert f"halt port: {base + 1} (the console's port + 1) is not free" in c.log()
        assert httpx.post(url).json() == {"state": "halted"}
        c.stop()


def test_halt_port_with_the_loop_in_the_server_thread(start_console, tmp_path):
    """--loop-thread (no loop process, no shared channel): the server passes the port's halts on
    to its loop (journaled "through the server")."""
    c = start_console("--plant", "ideal", "--no-viewer", "--loop-thread", data_dir=tmp_path / "thread")
    with c.client(auth=False) as anon, c.client() as auth, httpx.Client(timeout=10) as port:
        url = halt_url(c)
        for _ in range(5):
            timed_port_halt(port, url)
            deadline = time.monotonic() + 2.0
            while anon.get("/api/state").json()["state"] != "halted":
                assert time.monotonic() < deadline, "the halt was not passed on"
                time.sleep(0.01)
            assert_halted(anon)
            reset(auth)
        wait_until(lambda: sum(e["source"] == "halt port" and e["kind"] == "command"
                               for e in anon.get("/api/events", params={"limit": 50}).json()) >= 5,
                   timeout=5, what="the five halt-port commands journaled")
        last = newest_port_command(anon)
        assert last["data"]["to_loop"] == "through the server", last
