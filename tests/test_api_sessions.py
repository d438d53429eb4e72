"""Sessions through a real console (simulated ideal plant): every park, engage, move and stream is
logged per cycle and browsable like runs (GET /api/sessions, /{id}, /{id}/log.csv); a halt ends
the session with its reason; a session's log stops at its bound ([logs] session_max_mb) with a
journal warning; an unwritable session log directory is reported, and the motion goes on.

Sources: docs/API.md, "Sessions: the per-cycle log of every operating mode"."""
from __future__ import annotations

import json
import re
import secrets
import shutil
import time

import pytest
import websockets.sync.client as ws_client
from support.modes import ensure_holding
from support.wait import wait_until

from control_core.config import load_config
from control_core.runtime.records import LOG_COLUMNS

CFG = load_config()
RATE_HZ = CFG.control.rate_hz
ID = re.compile(r"^(park|engage|move|stream)-\d{8}T\d{6}-[0-9a-f]{6}$")


def _console(base, extra_toml: str | None = None):
    from support.console import Console, lenient_stall_config
    args = ["--plant", "ideal", "--no-viewer"]
    if extra_toml is not None:
        path = lenient_stall_config(base)
        path.write_text(re.sub(r"(?m)^session_max_mb = [0-9.]+", extra_toml, path.read_text()))
        args = ["--config", str(path), *args]
    return Console(base / "data", secrets.token_urlsafe(24), args, base / "console.log")


@pytest.fixture(scope="module")
def sessions_console(tmp_path_factory):
    c = _console(tmp_path_factory.mktemp("sessions-console"))
    yield c
    c.stop()


@pytest.fixture(scope="module")
def bounded_console(tmp_path_factory):
    c = _console(tmp_path_factory.mktemp("bounded-console"), "session_max_mb = 0.02")
    yield c
    c.stop()


def sessions(c) -> list[dict]:
    r = c.get("/api/sessions")
    assert r.status_code == 200, r.text
    assert int(r.headers["X-Total-Count"]) >= len(r.json())
    return r.json()


def session(c, sid: str) -> dict:
    r = c.get(f"/api/sessions/{sid}")
    assert r.status_code == 200, r.text
    return r.json()


def ended(c, sid: str, timeout: float = 10.0) -> dict:
    return wait_until(lambda: (s := session(c, sid))["status"] == "ended" and s, timeout,
                      what=f"session {sid} ended", detail=lambda: session(c, sid))


STATE, U1 = LOG_COLUMNS.index("state"), LOG_COLUMNS.index("u1_V")


def log_rows(c, sid: str) -> list[list[str]]:
    r = c.get(f"/api/sessions/{sid}/log.csv")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/csv")
    assert f'filename="session-{sid}.csv"' in r.headers["content-disposition"]
    lines = r.text.splitlines()
    assert lines[0] == ",".join(LOG_COLUMNS)
    return [line.split(",") for line in lines[1:]]


def current_session(console) -> str | None:
    with ws_client.connect(console.ws_url, open_timeout=10) as tel:
        frame = json.loads(tel.recv(timeout=5))
    return (frame.get("motion") or {}).get("session")


def assert_rows_match_cycles(c, s: dict) -> None:
    """Rows: every cycle of the session, as many as its wall-clock duration holds."""
    rows = log_rows(c, s["id"])
    assert len(rows) == s["rows"], (len(rows), s)
    expected = (s["ended"] - s["started"]) * RATE_HZ
    assert 0.7 * expected - 10 <= s["rows"] <= 1.1 * expected + 10, (expected, s)
    assert s["log_error"] is None and s["log_bytes"] > 0, s


def test_engage_move_and_park_are_sessions_with_their_cycles(sessions_console):
    with sessions_console.client() as c:
        before = {s["id"] for s in sessions(c)}
        assert c.post("/api/engage").status_code == 200
        sessions_console.wait_state(("holding",), 60)
        time.sleep(1.0)
        engage_id = current_session(sessions_console)
        assert engage_id and engage_id.startswith("engage-") and ID.match(engage_id), engage_id
        assert session(c, engage_id)["status"] == "active"
        pose = dict(zip(("x", "y", "z", "alpha", "beta", "gamma"), CFG.motion.neutral_pose))
        r = c.post("/api/move", json={"pose": {**pose, "z": pose["z"] + 3.0}})
        assert r.status_code == 200, r.text
        sessions_console.wait_state(("holding",), 60)
        time.sleep(0.5)
        assert c.post("/api/park").status_code == 200
        sessions_console.wait_state(("parked",), 90)
        new = [s for s in sessions(c) if s["id"] not in before]
        assert [s["kind"] for s in new] == ["park", "move", "engage"], new
        done = {s["kind"]: ended(c, s["id"]) for s in new}
    for s in done.values():
        assert ID.match(s["id"]) and s["user"] == "console" and s["halt_reason"] is None, s
    assert done["engage"]["end_state"] == "holding" and done["move"]["end_state"] == "holding"
    assert done["park"]["end_state"] == "parked"
    with sessions_console.client() as c:
        for s in done.values():
            assert_rows_match_cycles(c, s)
        states = {row[STATE] for row in log_rows(c, done["engage"]["id"])}
        assert states == {"moving", "holding"}, states
        assert log_rows(c, done["park"]["id"])[-1][STATE] == "parked"
        assert current_session(sessions_console) is None        # parked: no session
        page = c.get("/api/sessions", params={"limit": 1, "offset": 1})
        assert [s["id"] for s in page.json()] == [done["move"]["id"]]
        assert c.get("/api/sessions/no-such-session").status_code == 404
        assert c.get("/api/sessions/no-such-session/log.csv").status_code == 404
        assert c.get("/api/sessions", params={"limit": 0}).status_code == 422


def test_a_halt_ends_the_session_with_its_reason(sessions_console):
    with sessions_console.client() as c:
        if c.get("/api/state").json()["state"] == "halted":
            assert c.post("/api/halt/reset").status_code == 200
        assert c.post("/api/engage").status_code == 200
        sessions_console.wait_state(("moving",), 10)
        time.sleep(0.3)
        sid = current_session(sessions_console)
        assert sid and sid.startswith("engage-")
        assert c.post("/api/halt").status_code == 200
        sessions_console.wait_state(("halted",), 10)
        s = ended(c, sid)
        assert s["end_state"] == "halted" and "operator halt" in s["halt_reason"], s
        rows = log_rows(c, sid)
        assert rows[-1][STATE] == "halted" and len(rows) == s["rows"]
        assert [float(v) for v in rows[-1][U1:U1 + 6]] == [0.0] * 6     # u1..u6: valves zero
        assert c.post("/api/halt/reset").status_code == 200
        assert session(c, sid)["rows"] == s["rows"]     # nothing logged to it after its end


def test_a_stream_is_a_session_through_the_hold_after_it(sessions_console):
    with sessions_console.client() as c:
        if c.get("/api/state").json()["state"] == "halted":
            assert c.post("/api/halt/reset").status_code == 200
        ensure_holding(sessions_console, c)
        assert c.post("/api/stream/start", json={"source": "ws"}).status_code == 200
        sid = wait_until(lambda: (x := current_session(sessions_console)) and x.startswith("stream-") and x, 5)
        with ws_client.connect(sessions_console.url.replace("http", "ws") + "/ws/stream", open_timeout=10) as ws:
            ws.send(json.dumps({"token": sessions_console.token}))
            pose = dict(zip(("x", "y", "z", "alpha", "beta", "gamma"), CFG.motion.neutral_pose))
            for k in range(60):
                ws.send(json.dumps({"pose": {**pose, "z": pose["z"] + 0.02 * k}}))
                time.sleep(1 / 60)
        assert c.post("/api/stream/stop").status_code == 200
        time.sleep(0.5)
        assert session(c, sid)["status"] == "active" and current_session(sessions_console) == sid
        assert c.post("/api/engage").status_code == 200        # the next mode command ends it
        s = ended(c, sid)
        assert s["kind"] == "stream" and s["end_state"] == "holding", s
        states = [row[STATE] for row in log_rows(c, sid)]
        assert states[0] == "streaming" and states[-1] == "holding" and "streaming" in states
        assert_rows_match_cycles(c, s)
        sessions_console.wait_state(("holding",), 60)


def test_an_unwritable_session_log_directory_is_reported_not_a_crash(sessions_console):
    logs = sessions_console.data_dir / "logs" / "sessions"
    aside = logs.with_name("sessions-aside")
    with sessions_console.client() as c:
        if c.get("/api/state").json()["state"] == "halted":
            assert c.post("/api/halt/reset").status_code == 200
        ensure_holding(sessions_console, c)
        logs.rename(aside)
        logs.write_text("not a directory\n")     # as root, a read-only mode would not stop a write
        try:
            pose = dict(zip(("x", "y", "z", "alpha", "beta", "gamma"), CFG.motion.neutral_pose))
            assert c.post("/api/move", json={"pose": {**pose, "x": 1.0}}).status_code == 200
            sessions_console.wait_state(("holding",), 60)
            sid = current_session(sessions_console)
            s = wait_until(lambda: (x := session(c, sid))["log_error"] and x, 5)
            assert "cannot be written" in s["log_error"] and s["rows"] == 0, s
            events = c.get("/api/events", params={"kind": "warning"}).json()
            assert any(sid in e["message"] and "cannot be written" in e["message"] for e in events), events
            assert c.get("/api/health").status_code == 200
            assert c.get("/api/state").json()["state"] == "holding"
            assert c.post("/api/engage").status_code == 200     # the session still ends
            assert ended(c, sid)["end_state"] == "holding"
        finally:
            logs.unlink()
            _put_back(aside, logs)
        sessions_console.wait_state(("holding",), 60)


def _put_back(aside, logs) -> None:
    """The log directory moved aside renamed back, even when the console made a new one meanwhile
    (a session that began after the file was taken away): its files join the old ones first."""
    for _ in range(20):
        try:
            aside.rename(logs)
            return
        except OSError:
            if not logs.is_dir():
                raise
            for entry in logs.iterdir():      # files the console writes on keep their inode when moved
                entry.rename(aside / entry.name)
            try:
                logs.rmdir()
            except OSError:
                pass                          # yet another file appeared: round again
    raise AssertionError(f"{logs} kept being recreated; the old logs are left in {aside}")


def test_a_session_log_stops_at_its_bound_with_a_journal_warning(bounded_console):
    with bounded_console.client() as c:
        assert c.post("/api/engage").status_code == 200
        bounded_console.wait_state(("holding",), 60)
        sid = current_session(bounded_console)
        s = wait_until(lambda: (x := session(c, sid))["log_error"] and x, 10)
        assert "bound of 0.02 MB" in s["log_error"] and "session_max_mb" in s["log_error"], s
        time.sleep(0.5)
        s = session(c, sid)
        assert s["log_bytes"] <= 20000 and 10 < s["rows"] < 60, s
        rows = log_rows(c, sid)
        assert len(rows) == s["rows"]
        events = c.get("/api/events", params={"kind": "warning"}).json()
        assert any(sid in e["message"] and "session_max_mb" in e["message"] for e in events), events
        assert c.get("/api/state").json()["state"] == "holding"       # the motion goes on
