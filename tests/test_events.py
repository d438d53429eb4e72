"""The event journal (server/persistence/journal.py, GET /api/events): every state-changing command accepted
or refused with its source, halts and faults once each, warning bursts throttled, state changes;
newest first, filtered by kind and time, bounded pages; persistent across restarts, bounded in
size, surviving a storage error; the token never stored, logged or sent as telemetry."""
from __future__ import annotations

import asyncio
import json
import sqlite3
import threading
import time

import httpx
import pytest
import websockets

from server.persistence.journal import Journal, StateWatcher, warning_key
from server.persistence import Store

OPERATOR = {"operator halt (REST)": "rest", "operator halt (websocket)": "ws"}


def _events(console, **params) -> list[dict]:
    r = httpx.get(console.url + "/api/events", params=params, timeout=10)
    assert r.status_code == 200, r.text
    return r.json()


def _wait_for(console, predicate, timeout: float = 10.0, **params) -> list[dict]:
    deadline = time.monotonic() + timeout
    while True:
        events = _events(console, **params)
        if any(predicate(e) for e in events):
            return events
        assert time.monotonic() < deadline, f"no such event in {timeout} s: {events[:10]}"
        time.sleep(0.1)


# --- through the running console -------------------------------------------------------------------

def test_commands_accepted_and_refused_are_journaled_with_their_source(start_console):
    c = start_console("--plant", "ideal", "--no-viewer")
    with c.client() as client:
        assert client.put("/api/payload", json={"masses": [{"weight_kgf": 50.0, "position_cm": [0, 0, 0]}]}
                          ).status_code == 200
        assert client.put("/api/safety/threshold", json={"cond_halt": -5.0}).status_code == 422
    assert httpx.put(c.url + "/api/safety/threshold", json={"cond_halt": 900.0}).status_code == 401
    assert httpx.post(c.url + "/api/halt").status_code == 200
    # The journal's state watcher looks at the loop every JOURNAL_POLL_S: as an operator would,
    # reset once the halt is on record (a halt cleared within one look is journaled as its command).
    _wait_for(c, lambda e: e["kind"] == "halt")
    with c.client() as client:
        assert client.post("/api/halt/reset").status_code == 200
        assert client.post("/api/halt/reset").status_code == 409  # not halted any more

    events = _wait_for(c, lambda e: e["kind"] == "state" and "halt cleared" in e["message"], limit=100)
    ids = [e["id"] for e in events]
    assert ids == sorted(ids, reverse=True) and all(e["time"] > 0 for e in events)  # newest first
    by = [(e["kind"], e["source"], e["data"].get("request"), e["data"].get("status")) for e in events]
    assert ("command", "rest", "PUT /api/payload", 200) in by
    assert ("refused", "rest", "PUT /api/safety/threshold", 422) in by
    assert ("refused", "rest", "PUT /api/safety/threshold", 401) in by
    assert ("command", "rest", "POST /api/halt", 200) in by
    assert ("command", "rest", "POST /api/halt/reset", 200) in by
    assert ("refused", "rest", "POST /api/halt/reset", 409) in by
    payload = next(e for e in events if e["data"].get("request") == "PUT /api/payload")
    assert payload["data"]["body"] == {"masses": [{"weight_kgf": 50.0, "position_cm": [0, 0, 0]}]}
    refused = next(e for e in events if e["data"].get("status") == 409)
    assert "reset clears a halt" in refused["message"]
    halts = [e for e in events if e["kind"] == "halt"]
    assert len(halts) == 1 and halts[0]["source"] == "rest" and halts[0]["data"]["reason"] == "operator halt (REST)"
    assert not [e for e in events if e["kind"] == "fault"]
    assert any(e["kind"] == "state" and e["source"] == "cli" and "console started" in e["message"] for e in events)


def test_a_websocket_halt_is_journaled_as_ws(start_console):
    c = start_console("--plant", "ideal", "--no-viewer")

    async def halt():
        async with websockets.connect(c.ws_url, open_timeout=10) as ws:
            await ws.recv()
            await ws.send(json.dumps({"type": "halt"}))
            while json.loads(await asyncio.wait_for(ws.recv(), 5))["state"] != "halted":
                pass   # the connection stays open until the halt has taken

    asyncio.run(halt())
    events = _wait_for(c, lambda e: e["kind"] == "halt", kind="halt,command")
    assert any(e["kind"] == "command" and e["source"] == "ws" for e in events)
    halt_event = next(e for e in events if e["kind"] == "halt")
    assert halt_event["source"] == "ws" and "websocket" in halt_event["data"]["reason"]


def test_filters_and_page_bounds(start_console):
    c = start_console("--plant", "ideal", "--no-viewer")
    t_mid = None
    with c.client() as client:
        for i in range(5):
            client.put("/api/safety/threshold", json={"cond_halt": 900.0 + i})
            if i == 2:
                time.sleep(0.05)
                t_mid = time.time()
                time.sleep(0.05)
    commands = _events(c, kind="command")
    assert len(commands) >= 5 and {e["kind"] for e in commands} == {"command"}
    assert len(_events(c, kind="command", limit=2)) == 2
    recent = _events(c, kind="command", since=t_mid)
    assert len(recent) == 2 and all(e["time"] >= t_mid for e in recent)
    newest = commands[0]["id"]
    assert _events(c, after_id=newest) == []
    assert {e["kind"] for e in _events(c, kind="command,state")} <= {"command", "state"}
    for params, field in (({"limit": 0}, "limit"), ({"limit": 1001}, "limit"), ({"kind": "bogus"}, "kind"),
                          ({"since": "yesterday"}, "since"), ({"since": -1}, "since"), ({"kind": ","}, "kind")):
        r = httpx.get(c.url + "/api/events", params=params)
        assert r.status_code == 422 and field in r.text, (params, r.text)
    assert len(_events(c, limit=1000)) <= 1000


def test_the_journal_survives_a_restart(start_console, tmp_path):
    c = start_console("--plant", "ideal", "--no-viewer")
    with c.client() as client:
        client.put("/api/safety/threshold", json={"cond_halt": 901.0})
    _wait_for(c, lambda e: e["data"].get("body") == {"cond_halt": 901.0})
    c.stop()
    again = start_console("--plant", "ideal", "--no-viewer")
    events = _events(again, limit=1000)
    assert any(e["data"].get("body") == {"cond_halt": 901.0} for e in events)
    assert any("console stopping" in e["message"] for e in events)


def test_the_token_appears_in_no_journal_log_or_telemetry(start_console):
    c = start_console("--plant", "ideal", "--no-viewer", "--access-log")  # the query's name is in the access log
    token = c.token
    with c.client() as client:
        # The token sent where it does not belong: in a body, a query, a name.
        client.put("/api/safety/threshold", json={"cond_halt": 900.0, token: token})
        client.post("/api/trajectories", params={"name": token}, json={"preset": "experiment1"})
        client.put("/api/payload", json={"masses": [], "note": token})
    httpx.put(c.url + "/api/safety/threshold", headers={"Authorization": f"Bearer {token}x"}, json={})
    httpx.post(c.url + "/api/halt", headers=c.headers)
    httpx.post(c.url + "/api/halt/reset", headers=c.headers)

    async def frames():
        async with websockets.connect(c.ws_url, open_timeout=10) as ws:
            return [await asyncio.wait_for(ws.recv(), 10) for _ in range(5)]

    telemetry = asyncio.run(frames())
    events = _wait_for(c, lambda e: e["data"].get("status") == 401, limit=1000)
    assert len(events) >= 8
    stored = "\n".join(r[0] for r in sqlite3.connect(c.data_dir / "console.sqlite3").execute(
        "SELECT message || data FROM events"))
    c.stop()
    for where, text in (("journal", json.dumps(events)), ("database", stored), ("log", c.log()),
                        ("telemetry", "".join(telemetry))):
        assert token not in text, f"the token appears in the {where}"
    assert "[redacted]" in stored and "[redacted]" in c.log()  # the name in the query, in the access log
    assert "Logging error" not in c.log()


# --- the journal itself ----------------------------------------------------------------------------

@pytest.fixture
def store(tmp_path):
    s = Store(tmp_path)
    yield s
    s.close()


@pytest.mark.timing
def test_record_is_cheap_thread_safe_and_bounded(store):
    journal = Journal(store, max_events=1000)
    journal.start()
    try:
        def burst(n):
            for i in range(500):
                journal.record("command", "rest", f"thread {n} event {i}", {"i": i})

        threads = [threading.Thread(target=burst, args=(n,)) for n in range(4)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        per_call_s = (time.perf_counter() - t0) / 2000
        assert journal.flush(10.0)
        assert per_call_s < 0.01  # a queue put, not a disk write (generous: the machine is shared)
        count = store._one("SELECT COUNT(*) AS n FROM events")["n"]
        assert 1000 <= count <= 1000 + 500  # pruned to its size, at most one batch more
        newest = journal.events(limit=1)[0]
        assert newest["message"].endswith("event 499")
    finally:
        journal.stop()


def test_bad_kind_or_source_is_not_stored_and_does_not_raise(store):
    journal = Journal(store)
    journal.record("nonsense", "rest", "x")
    journal.record("command", "nowhere", "x")
    journal.record("command", "rest", "ok", {"nan": float("nan"), "deep": [[[[[[[[[1]]]]]]]]], "obj": object()})
    journal.flush()
    events = journal.events()
    assert len(events) == 1 and events[0]["data"]["nan"] is None


def test_a_storage_error_drops_the_batch_logs_once_and_goes_on(store, caplog):
    journal = Journal(store)
    journal.start()
    real = store.add_events
    store.add_events = lambda rows: (_ for _ in ()).throw(sqlite3.OperationalError("database or disk is full"))
    try:
        for i in range(50):
            journal.record("command", "rest", f"lost {i}")
            journal.flush()
        assert caplog.text.count("database or disk is full") == 1
        store.add_events = real
        journal.record("command", "rest", "kept")
        journal.flush()
        assert [e["message"] for e in journal.events()] == ["kept"]
    finally:
        store.add_events = real
        journal.stop()


def test_throttled_events_count_what_was_left_out(store):
    journal = Journal(store)
    for i in range(25):
        journal.record("refused", "rest", f"refused {i}", key="client-x", burst=10, every_s=60.0)
    journal.flush()
    assert len(journal.events(limit=100)) == 10
    journal._throttle["client-x"][0] -= 61  # a minute later
    journal.record("refused", "rest", "refused again", key="client-x", burst=10, every_s=60.0)
    journal.flush()
    assert journal.events(limit=1)[0]["data"]["suppressed"] == 15


def test_secrets_are_redacted_everywhere(store):
    journal = Journal(store)
    journal.add_secret("the-secret-token-value")
    journal.record("command", "rest", "has the-secret-token-value inside",
                   {"the-secret-token-value": ["x the-secret-token-value y"]})
    journal.flush()
    event = journal.events()[0]
    assert "the-secret-token-value" not in json.dumps(event)
    assert event["message"] == "has [redacted] inside"


def test_watcher_journals_each_halt_once_and_names_faults():
    class Sink:
        def __init__(self):
            self.events = []

        def record(self, kind, source, message, data=None, **kw):
            self.events.append((kind, source, message, data))

    snap = {"state": "idle", "halt_reason": None, "warnings": [], "t": 0.0, "run_id": None}
    sink = Sink()
    w = StateWatcher(sink, lambda: snap, OPERATOR, warning_every_s=10.0)
    w.poll()
    snap.update(state="running", run_id="r1", t=1.0)
    w.poll()
    w.poll()
    snap.update(state="halted", halt_reason="cond(D) = 1200.0 above the halt threshold 1000", t=2.5)
    for _ in range(5):
        w.poll()
    snap.update(state="idle", halt_reason=None)
    w.poll()
    snap.update(state="halted", halt_reason="operator halt (REST)")
    w.poll()
    w.poll()
    kinds = [(k, s) for k, s, _, _ in sink.events]
    assert kinds == [("state", "loop"), ("state", "loop"), ("fault", "loop"), ("state", "loop"), ("halt", "rest")]
    fault = sink.events[2]
    assert "cond(D) = 1200.0" in fault[2] and fault[3]["t"] == 2.5 and fault[3]["run_id"] == "r1"


def test_watcher_throttles_warning_bursts():
    class Sink:
        events = []

        def record(self, kind, source, message, data=None, **kw):
            self.events.append((kind, message, data))

    snap = {"state": "running", "halt_reason": None, "warnings": [], "t": 0.0}
    sink = Sink()
    w = StateWatcher(sink, lambda: snap, OPERATOR, warning_every_s=10.0)
    for i in range(100):  # the same warning, its number changing, every poll
        snap["warnings"] = [f"cond(D) rising at {500 + i}/s (warning above 500/s)", "valve saturated on link(s) 2"]
        w.poll()
    warnings = [e for e in sink.events if e[0] == "warning"]
    assert len(warnings) == 2
    assert warning_key("cond(D) rising at 512/s") == warning_key("cond(D) rising at 9.5e3/s")
