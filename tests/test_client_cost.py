"""Bounded cost per client on the main port: unfinished request heads (slowloris) neither hold the
port nor keep halts from being answered; a client's connections are bounded; a bad limit is refused.

Source: the console's requirements ("request-head timeout and a connection limit per client on
the main port"; "anyone may halt").
"""
from __future__ import annotations

import json
import os
import socket
import sqlite3
import subprocess
import sys
import time

import httpx
import pytest

from server.persistence import FINAL_STATUSES
from support.arming import arm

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
def slowloris_console(start_console):
    return start_console("--plant", "ideal", "--no-viewer")


@pytest.mark.timing
def test_halts_are_answered_while_300_request_heads_stay_unfinished(slowloris_console):
    socks = _open_partial_heads(slowloris_console.port, 300)
    try:
        times = []
        for _ in range(20):
            elapsed, status = _halt(slowloris_console.port)
            assert status == 200, f"halt answered {status} with 300 unfinished heads open"
            times.append(elapsed)
        assert max(times) < 1.0, f"slowest halt {max(times):.3f} s"
        with slowloris_console.client(auth=False) as c:
            assert c.get("/api/state").json()["state"] == "halted"
    finally:
        for s in socks:
            s.close()


@pytest.mark.timing
def test_an_unfinished_head_is_closed_after_the_head_timeout(start_console):
    console = start_console("--plant", "ideal", "--no-viewer", "--head-timeout", "1")
    with socket.create_connection(("127.0.0.1", console.port), timeout=5) as s:
        s.sendall(PARTIAL_HEAD)
        t0 = time.monotonic()
        assert _closed_by_server(s, 6.0), "an unfinished head was kept open"
        assert time.monotonic() - t0 < 5.0


@pytest.mark.timing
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


@pytest.mark.timing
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


@pytest.mark.timing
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


# --- unauthenticated journal writes: throttled and aggregated -----------------------------------

def test_a_flood_under_one_key_is_a_few_events_and_one_summary(tmp_path):
    from server.persistence.journal import Journal
    from server.persistence import Store

    journal = Journal(Store(tmp_path / "data"))
    for _ in range(10_000):
        journal.record("command", "rest", "halt: POST /api/halt → 200", key="k", every_s=10.0, burst=5,
                       label="unauthenticated POST halt → 200 from 10.0.0.9")
    journal.flush()
    assert len(journal.events(limit=1000)) == 5
    journal._throttle["k"][0] -= 11  # the interval is over
    journal.flush()
    events = journal.events(limit=1000)
    assert len(events) == 6
    summary = events[0]
    assert summary["message"] == "9995 more unauthenticated POST halt → 200 from 10.0.0.9 in the last 10 s"
    assert summary["data"]["suppressed"] == 9995 and summary["data"]["interval_s"] == 10.0
    journal.flush()
    assert len(journal.events(limit=1000)) == 6  # counted once


def test_what_is_left_out_is_summed_up_when_the_journal_stops(tmp_path):
    from server.persistence.journal import Journal
    from server.persistence import Store

    store = Store(tmp_path / "data")
    journal = Journal(store)
    journal.start()
    for _ in range(50):
        journal.record("refused", "ws", "refused websocket", key="w", every_s=3600.0, burst=2, label="refusals")
    journal.stop()
    messages = [e["message"] for e in Journal(store).events(limit=100)]
    assert messages.count("refused websocket") == 2 and "48 more refusals in the last 3600 s" in messages


def test_many_keys_stay_bounded_and_keep_their_counts(tmp_path):
    from server.persistence.journal import MAX_THROTTLE_KEYS, Journal
    from server.persistence import Store

    journal = Journal(Store(tmp_path / "data"))
    for i in range(3 * MAX_THROTTLE_KEYS):
        for _ in range(3):
            journal.record("refused", "rest", f"from {i}", key=f"c{i}", burst=1, label=f"from {i}")
    assert len(journal._throttle) <= MAX_THROTTLE_KEYS + 1
    while rows := journal._take(block=False):
        journal._write_batch(rows)
    journal._write_batch(journal._summaries(time.time() + 3600, every=True))
    rows = _event_rows(tmp_path / "data")
    kept = sum(1 for r in rows if r[2].startswith("from"))
    summed = sum(json.loads(r[3])["suppressed"] for r in rows if " more from " in r[2])
    assert kept + summed == 3 * 3 * MAX_THROTTLE_KEYS  # nothing is lost when keys are forgotten


def _event_rows(data_dir) -> list[tuple]:
    db = sqlite3.connect(data_dir / "console.sqlite3")
    try:
        return db.execute("SELECT kind, source, message, data FROM events ORDER BY id").fetchall()
    finally:
        db.close()


def test_10000_unauthenticated_requests_grow_the_journal_by_a_bounded_number_of_rows(start_console):
    import threading

    console = start_console("--plant", "ideal", "--no-viewer")
    with console.client() as c:
        c.post("/api/halt")
    console_rows = len(_event_rows(console.data_dir))
    requests = [("POST", "/api/halt", None, None),                      # public: 200
                ("POST", "/api/safety/check", {"trajectory": 5}, None),  # public, invalid: 422
                ("POST", "/api/nowhere", None, None),                   # unrouted: 404
                ("POST", "/api/halt", None, "Bearer wrong-token")]      # a wrong token on a public one
    per_thread, threads_n = 2500, 4
    sent = {}

    def flood(k: int) -> None:
        method, path, body, auth = requests[k]
        headers = {"Authorization": auth} if auth else {}
        with httpx.Client(base_url=console.url, timeout=10.0, headers=headers) as c:
            for _ in range(per_thread):
                r = c.request(method, path, json=body)
                sent[(path, r.status_code, auth)] = sent.get((path, r.status_code, auth), 0) + 1

    threads = [threading.Thread(target=flood, args=(k,)) for k in range(threads_n)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    elapsed = time.monotonic() - t0
    assert sum(sent.values()) == per_thread * threads_n
    assert console.stop() == 0
    rows = _event_rows(console.data_dir)[console_rows:]
    unauth = [r for r in rows if r[1] == "rest" and (r[2].startswith(("halt", "refused", "safety"))
                                                     or " more unauthenticated " in r[2])]
    # per cause and client: 5 per 10 s interval and one summary per interval, whatever the count
    intervals = elapsed / 10.0 + 2
    assert len(unauth) <= 4 * 6 * intervals + 10, f"{len(unauth)} rows for 10,000 requests in {elapsed:.0f} s"
    assert len(rows) < 400
    summaries = [r for r in rows if " more unauthenticated " in r[2]]
    assert summaries, rows[-5:]
    counted = sum(json.loads(r[3]).get("suppressed", 0) for r in rows) + \
        sum(1 for r in rows if " more unauthenticated " not in r[2] and r[1] == "rest"
            and not r[2].startswith("console"))
    assert counted >= 10_000 - 10, f"{counted} of 10,000 requests counted in the journal"


def test_requests_with_the_token_are_journaled_one_by_one(start_console):
    console = start_console("--plant", "ideal", "--no-viewer")
    with console.client() as c:
        for _ in range(30):
            assert c.post("/api/halt").status_code == 200
    assert console.stop() == 0
    halts = [r for r in _event_rows(console.data_dir) if r[2].startswith("halt: POST /api/halt")]
    assert len(halts) == 30


# --- files 0600, nothing left behind by serve ---------------------------------------------------

def _descendants(pid: int) -> list[int]:
    """The processes below `pid`, read from /proc."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _large_upload(console) -> None:
    """A CSV over the large-body bound: parsed and stored by the upload worker process."""
    from server.loop_host.workers import LARGE_BODY_BYTES

    rows = "".join(f"{k * 0.01:.2f},0,0,80,0,0,0\n" for k in range(LARGE_BODY_BYTES // 16))
    body = "t,x,y,z,alpha,beta,gamma\n" + rows
    assert len(body) > LARGE_BODY_BYTES
    with console.client(timeout=60) as c:
        r = c.post("/api/trajectories", content=body, headers={"Content-Type": "text/csv"})
        assert r.status_code == 201, r.text


@pytest.mark.parametrize("how", ["SIGTERM", "SIGINT", "SIGKILL"])
def test_serve_leaves_no_process_behind(start_console, how):
    import signal

    console = start_console("--plant", "ideal")   # the 3D view too
    _large_upload(console)
    deadline = time.monotonic() + 10
    while len(procs := _descendants(console.proc.pid)) < 4 and time.monotonic() < deadline:
        time.sleep(0.05)  # the loop process, the halt port, the upload worker, the resource tracker
    assert len(procs) >= 4, procs
    console.proc.send_signal(getattr(signal, how))
    console.proc.wait(30)
    deadline = time.monotonic() + 10
    while (left := [p for p in procs if _alive(p)]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not left, {p: open(f"/proc/{p}/cmdline").read().replace("\0", " ")[:120] for p in left}


def _loose_files(data_dir) -> list[str]:
    loose = []
    for root, dirs, files in os.walk(data_dir):
        for name in dirs + files:
            path = os.path.join(root, name)
            mode = os.lstat(path).st_mode & 0o777
            if mode & 0o077:
                loose.append(f"{path} {mode:o}")
    if os.stat(data_dir).st_mode & 0o077:
        loose.append(f"{data_dir} {os.stat(data_dir).st_mode & 0o777:o}")
    return loose


def test_the_data_directory_is_its_owners_only(start_console, tmp_path):
    data = tmp_path / "data"
    console = start_console("--plant", "ideal", "--no-viewer", data_dir=data)
    _large_upload(console)
    with console.client() as c:  # a run: its log
        traj = c.post("/api/trajectories", json={"name": "still", "samples": [
            {"t": float(t), "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0} for t in (0, 1)]}).json()
        run = c.post("/api/runs", json={"trajectory_id": traj["id"], "controller": "computed_force"})
        assert run.status_code == 201, run.text
    console.wait_run(run.json()["id"], FINAL_STATUSES, timeout=120)
    assert console.stop() == 0
    assert any(f.endswith(".csv") for _, _, fs in os.walk(data) for f in fs)
    assert _loose_files(data) == []


def test_files_an_older_console_left_readable_are_made_private(start_console, tmp_path):
    data = tmp_path / "data"
    console = start_console("--plant", "ideal", "--no-viewer", data_dir=data)
    assert console.stop() == 0
    for root, dirs, files in os.walk(data):
        for name in files:
            os.chmod(os.path.join(root, name), 0o644)
        for name in dirs:
            os.chmod(os.path.join(root, name), 0o755)
    os.chmod(data, 0o755)
    (data / "notes.txt").write_text("left by someone\n")
    os.chmod(data / "notes.txt", 0o666)
    console = start_console("--plant", "ideal", "--no-viewer", data_dir=data)
    assert _loose_files(data) == []
    assert console.stop() == 0


def test_the_store_creates_its_database_private_whatever_the_umask(tmp_path):
    from server.persistence import Store

    old = os.umask(0o022)
    try:
        store = Store(tmp_path / "data")
        store.close()
    finally:
        os.umask(old)
    for name in os.listdir(tmp_path / "data"):
        path = tmp_path / "data" / name
        if path.is_file():
            assert path.stat().st_mode & 0o077 == 0, f"{name} {path.stat().st_mode & 0o777:o}"


# --- a motion interrupted by a crash restarts latched ------------------------------------------

def _emulator(tmp_path):
    import re

    from support import REPO

    log_path = tmp_path / "emulator.log"
    out = open(log_path, "wb")
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "emulator", "--port", "0", "--plant", "ideal"],
                            cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 30
    while not (m := re.search(r"udp://127\.0\.0\.1:(\d+)", log_path.read_text())):
        assert proc.poll() is None and time.monotonic() < deadline, log_path.read_text()
        time.sleep(0.05)
    return proc, m.group(0)


def _wait_file(path, present: bool, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while path.exists() != present:
        assert time.monotonic() < deadline, f"{path} {'absent' if present else 'still there'} after {timeout} s"
        time.sleep(0.02)


@pytest.mark.parametrize("mode", ["park", "stream"])
def test_killed_during_a_motion_on_hardware_it_restarts_latched(start_console, tmp_path, mode):
    from server.persistence.motion_marker import FILE_NAME, MotionMarker

    emulator, url = _emulator(tmp_path)
    try:
        data = tmp_path / "data"
        args = ("--hardware", url, "--no-viewer")
        first = start_console(*args, data_dir=data)
        with first.client() as c:
            arm(c)   # live hardware: each motion command is armed first
            assert c.post("/api/engage").status_code == 200   # lifted first
            first.wait_state(("holding",), timeout=30)
            arm(c)
            if mode == "park":
                assert c.post("/api/park").status_code == 200
                first.wait_state(("parking",), timeout=10)
            else:
                r = c.post("/api/stream/start", json={"controller": "computed_force"})
                assert r.status_code == 200, r.text
                first.wait_state(("streaming",), timeout=10)
        expected = "parking" if mode == "park" else "streaming"
        deadline = time.monotonic() + 5
        while MotionMarker(data).read() != {"state": expected, "since": pytest.approx(time.time(), abs=60)}:
            assert time.monotonic() < deadline, MotionMarker(data).read()
            time.sleep(0.02)
        first.kill()
        second = start_console(*args, data_dir=data)
        with second.client() as c:
            state = second.wait_state(("halted",), timeout=5)
            assert state["halt_reason"].startswith("previous motion interrupted"), state
            assert expected in state["halt_reason"]
            assert c.post("/api/engage").status_code == 409   # latched until reset
            assert c.post("/api/halt/reset").status_code == 200
        _wait_file(data / FILE_NAME, False)
        assert second.stop() == 0
        third = start_console(*args, data_dir=data)   # a clean stop: no latch
        with third.client(auth=False) as c:
            assert c.get("/api/state").json()["state"] != "halted"
    finally:
        emulator.kill()
        emulator.wait(10)


def test_a_clean_stop_during_a_motion_does_not_latch_the_next_start(start_console, tmp_path):
    from server.persistence.motion_marker import FILE_NAME

    data = tmp_path / "data"
    first = start_console("--plant", "ideal", "--no-viewer", data_dir=data)
    with first.client() as c:
        assert c.post("/api/engage").status_code == 200
    first.wait_state(("moving", "holding"), timeout=10)
    _wait_file(data / FILE_NAME, True)
    assert first.stop() == 0
    assert not (data / FILE_NAME).exists()


def test_a_marker_left_on_the_simulator_is_journaled_and_cleared(start_console, tmp_path):
    from server.persistence.motion_marker import FILE_NAME

    data = tmp_path / "data"
    data.mkdir()
    (data / FILE_NAME).write_text('{"state": "stre')   # half-written when the process died
    console = start_console("--plant", "ideal", "--no-viewer", data_dir=data)
    with console.client(auth=False) as c:
        assert c.get("/api/state").json()["state"] == "idle"   # the simulated plant restarts at rest
        deadline = time.monotonic() + 5
        while not any("previous motion interrupted: unknown" in e["message"]
                      for e in c.get("/api/events", params={"kind": "warning"}).json()):
            assert time.monotonic() < deadline
            time.sleep(0.05)
    assert not (data / FILE_NAME).exists()
