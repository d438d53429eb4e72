"""The emergency halt waits for nothing: not for a 100k-sample upload being parsed and checked,
not for a stalled control loop process, not for a body over the size limit.

Against a real `stewart-console serve` on loopback. Each halt is timed from the client: the
answers' median must be within HALT_ANSWER_S and their p99 within it plus the host's worst
scheduling lateness measured meanwhile (support/timing.py; the bench, bench/bench_halt.py,
prints the absolute p99 figures), each be 200 {"state": "halted"}, and the
console must then read halted with the halt's reason. The thread that times the halts runs at a
raised priority where it may (as the console's own event loop does): on a machine busy with
other work, it measures the console, not its own wait for a CPU.
"""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import threading
import time

import httpx
import pytest
from support.runs import csv_trajectory, loop_pid  # noqa: F401
from support.timing import HALT_ANSWER_S, assert_latencies, measuring_priority, within
from websockets.sync.client import connect

REST_REASON = "operator halt (REST)"
WS_REASON = "operator halt (websocket)"


def timed_halt(client: httpx.Client, **kwargs) -> float:
    t0 = time.perf_counter()
    r = client.post("/api/halt", **kwargs)
    elapsed = time.perf_counter() - t0
    assert r.status_code == 200 and r.json() == {"state": "halted"}, r.text
    return elapsed


def assert_halted(client: httpx.Client, reason: str | None = REST_REASON) -> dict:
    state = client.get("/api/state").json()
    assert state["state"] == "halted", state
    if reason is not None:
        assert state["halt_reason"] == reason, state
    return state


@pytest.fixture
def ideal_console(start_console):
    return start_console("--plant", "ideal", "--no-viewer")


@pytest.mark.slow
def test_halt_during_a_100k_sample_csv_upload(ideal_console, host_noise):
    """Halts sent while a 100k-sample CSV is uploaded, parsed and checked: every one halts and
    is answered at once; the upload itself succeeds."""
    body = csv_trajectory(100_000).encode()
    assert len(body) < 5 * 1024 * 1024
    uploads: list[httpx.Response] = []

    def upload() -> None:
        with ideal_console.client(timeout=120) as c:
            uploads.append(c.post("/api/trajectories", content=body, headers={"Content-Type": "text/csv"}))

    halts: list[float] = []
    with measuring_priority(), ideal_console.client(auth=False) as anon, ideal_console.client() as c:
        timed_halt(anon)  # connection up
        c.post("/api/halt/reset")
        worker = threading.Thread(target=upload)
        worker.start()
        time.sleep(0.05)
        while worker.is_alive():
            halts.append(timed_halt(anon))
            assert_halted(anon)
            assert c.post("/api/halt/reset").status_code == 200
            time.sleep(0.01)
        worker.join()
    assert uploads[0].status_code == 201, uploads[0].text
    assert uploads[0].json()["check"]["ok"]
    assert len(halts) >= 10, f"only {len(halts)} halts during the upload: it was too quick to load the server"
    assert_latencies(halts, HALT_ANSWER_S, host_noise, "halt answer")


@pytest.mark.slow
def test_halt_while_the_loop_process_is_stalled(ideal_console, host_noise):
    """SIGSTOP of the loop process for 2.5 s: every halt is answered at once and the console
    reads halted (the websocket's halt too); the supervisor finds the stall (a halt with that
    reason) and 503s what needs the loop; reset brings a new loop process and the console works
    again."""
    halts: list[float] = []
    with (measuring_priority(), ideal_console.client(auth=False) as anon, ideal_console.client() as c,
          connect(ideal_console.ws_url) as ws):
        timed_halt(anon)
        assert c.post("/api/halt/reset").status_code == 200
        pid = loop_pid(ideal_console)
        os.kill(pid, signal.SIGSTOP)
        try:
            t0 = time.perf_counter()
            ws.send(json.dumps({"type": "halt"}))  # the websocket's halt takes the same path
            while anon.get("/api/state").json()["state"] != "halted":
                assert within(time.perf_counter() - t0, HALT_ANSWER_S, host_noise), "the websocket halt did not take at once"
            assert_halted(anon, reason=WS_REASON)
            t_end = time.monotonic() + 2.5
            while time.monotonic() < t_end:
                halts.append(timed_halt(anon))
                state = assert_halted(anon, reason=None)
                assert state["halt_reason"] == WS_REASON or "stalled" in state["halt_reason"], state
                time.sleep(0.02)
        finally:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:  # the supervisor killed the stalled process
                pass
        state = assert_halted(anon, reason=None)
        assert re.fullmatch(r"control loop stalled for \d+\.\d s", state["halt_reason"]), state
        r = c.put("/api/safety/threshold", json={"cond_halt": 900.0})
        assert r.status_code == 503 and "stalled" in r.json()["detail"], r.text
        assert c.post("/api/halt/reset").status_code == 200
        assert c.get("/api/state").json()["state"] == "idle"
        assert loop_pid(ideal_console) != pid
        assert c.put("/api/safety/threshold", json={"cond_halt": 900.0}).status_code == 200
    assert len(halts) >= 20
    assert_latencies(halts, HALT_ANSWER_S, host_noise, "halt answer")


@pytest.mark.slow
def test_halt_with_a_body_over_the_limit(ideal_console, host_noise):
    """A 6 MB body (over the 5 MB limit that answers 413 elsewhere), announced or chunked,
    still halts at once; the connection stays usable."""
    big = b"x" * (6 * 1024 * 1024)
    halts: list[float] = []
    with measuring_priority(), ideal_console.client(auth=False) as anon, ideal_console.client() as c:
        assert c.post("/api/trajectories", content=big,
                      headers={"Content-Type": "text/csv"}).status_code == 413  # the limit holds elsewhere
        for k in range(24):
            if k % 2:
                halts.append(timed_halt(anon, content=big))
            else:
                halts.append(timed_halt(anon, content=iter([big[:1 << 20]] * 6)))  # chunked, no length
            assert_halted(anon)
            assert c.post("/api/halt/reset").status_code == 200
    assert_latencies(halts, HALT_ANSWER_S, host_noise, "halt answer")


@pytest.mark.slow
def test_halt_from_a_raw_socket_before_its_body(ideal_console):
    """A halt whose headers announce a 6 MB body it never sends halts all the same: the body
    is not waited for."""
    with ideal_console.client(auth=False) as anon, ideal_console.client() as c:
        timed_halt(anon)
        assert c.post("/api/halt/reset").status_code == 200
        with socket.create_connection(("127.0.0.1", ideal_console.port), timeout=5) as s:
            s.sendall(b"POST /api/halt HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                      b"Content-Length: 6291456\r\n\r\n{")
            answer = b""
            while b'{"state":"halted"}' not in answer:  # headers and body may come apart
                chunk = s.recv(4096)
                assert chunk, f"connection closed after {answer!r}"
                answer += chunk
        assert answer.startswith(b"HTTP/1.1 200"), answer
        assert_halted(anon)
