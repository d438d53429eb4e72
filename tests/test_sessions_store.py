"""Session logs in the store, without a server (server/persistence/sessions.py): the rows of a
session's records, its end marker never a second row, the bound of its log, an unwritable log
reported once, and a session left active by a dying console interrupted at the next start."""
from __future__ import annotations

import numpy as np

from control_core.runtime.loop import LOG_COLUMNS, CycleRecord
from server.persistence import RecordQueue, RunLogWriter, SessionLogs, Store, read_complete_rows

HEADER = ",".join(LOG_COLUMNS)


def rec(cycle: int, session: str, state: str = "holding", end: bool = False, reason=None) -> CycleRecord:
    z = np.zeros(6)
    return CycleRecord(run_id=None, cycle=cycle, t=0.0, state=state, r=z, xi=z, u=z, k=z, f=z,
                       pose=np.array([0, 0, 88.0, 0, 0, 0]), cond=10.0, margins=np.zeros((6, 2)), pose_cmd=None,
                       halt_reason=reason, session=session, session_end=end)


def writer(store, max_bytes=10**6, reports=None, users=None):
    sessions = SessionLogs(store, HEADER, max_bytes, user_of=(users or {}).get,
                           report=lambda m, d: reports.append(m) if reports is not None else None)
    w = RunLogWriter(store, LOG_COLUMNS, metrics_for=lambda r: None, halt_reason=lambda: None,
                     records=RecordQueue(), sessions=sessions)
    w.start()
    return w


def test_rows_end_marker_and_halt_reason(tmp_path):
    store = Store(tmp_path)
    w = writer(store, users={"move": "ada"})
    sink = w.records
    for c in range(10):
        sink(rec(c, "move-20260101T000000-abcdef", "moving" if c < 5 else "holding"))
    sink(rec(9, "move-20260101T000000-abcdef", "holding", end=True))       # ended by the next command
    for c in range(10, 14):
        sink(rec(c, "park-20260101T000001-abcdef", "parking"))
    sink(rec(14, "park-20260101T000001-abcdef", "halted", end=True, reason="operator halt"))
    assert w.drain()
    move = store.get_session("move-20260101T000000-abcdef")
    assert move["status"] == "ended" and move["rows"] == 10 and move["end_state"] == "holding"
    assert move["kind"] == "move" and move["user"] == "ada" and move["halt_reason"] is None
    park = store.get_session("park-20260101T000001-abcdef")
    assert park["rows"] == 5 and park["end_state"] == "halted" and park["halt_reason"] == "operator halt"
    lines = read_complete_rows(store.session_log_path(move["id"]), HEADER).decode().splitlines()
    assert lines[0] == HEADER and len(lines) == 11 and move["log_bytes"] == sum(len(x) + 1 for x in lines)
    assert [s["id"] for s in store.list_sessions()] == [park["id"], move["id"]]
    assert store.count_sessions() == 2 and store.list_sessions(1, 1)[0]["id"] == move["id"]
    w.stop()


def test_the_bound_stops_the_log_once_with_a_report(tmp_path):
    store = Store(tmp_path)
    reports: list = []
    w = writer(store, max_bytes=4000, reports=reports)
    for c in range(200):
        w.records(rec(c, "engage-20260101T000000-000001"))
    w.records(rec(200, "engage-20260101T000000-000001", end=True))
    assert w.drain()
    s = store.get_session("engage-20260101T000000-000001")
    assert s["log_bytes"] <= 4000 and 0 < s["rows"] < 200 and "session_max_mb" in s["log_error"], s
    assert len(reports) == 1 and "bound of 0.004 MB" in reports[0]
    size = store.session_log_path(s["id"]).stat().st_size
    assert size == s["log_bytes"]
    w.stop()


def test_an_unwritable_log_is_reported_and_the_session_still_ends(tmp_path):
    store = Store(tmp_path)
    store.sessions_dir.parent.mkdir(parents=True, exist_ok=True)
    store.sessions_dir.write_text("a file where the directory should be\n")
    reports: list = []
    w = writer(store, reports=reports)
    for c in range(5):
        w.records(rec(c, "stream-20260101T000000-000002", "streaming"))
    w.records(rec(5, "stream-20260101T000000-000002", "parked", end=True))
    assert w.drain()
    s = store.get_session("stream-20260101T000000-000002")
    assert s["status"] == "ended" and s["rows"] == 0 and "cannot be written" in s["log_error"], s
    assert len(reports) == 1
    w.stop()


def test_a_session_left_active_is_interrupted_at_the_next_start(tmp_path):
    store = Store(tmp_path)
    w = writer(store)
    for c in range(7):
        w.records(rec(c, "move-20260101T000000-000003"))
    assert w.drain()
    assert store.get_session("move-20260101T000000-000003")["status"] == "active"
    with open(store.session_log_path("move-20260101T000000-000003"), "a") as fh:
        fh.write("0.0,hold")        # a row half-written when the process died
    store.close()
    again = Store(tmp_path)
    assert again.recover_sessions() == ["move-20260101T000000-000003"]
    s = again.get_session("move-20260101T000000-000003")
    assert s["status"] == "interrupted" and "console process ended" in s["halt_reason"]
    assert again.session_log_path(s["id"]).read_bytes().endswith(b"\n")


def test_a_session_without_its_last_record_is_interrupted_when_the_next_begins(tmp_path):
    store = Store(tmp_path)
    w = writer(store)
    for c in range(4):
        w.records(rec(c, "move-20260101T000000-000004"))
    w.records(rec(0, "engage-20260101T000000-000005", "moving"))   # a new loop: its cycles from 0 again
    assert w.drain()
    old = store.get_session("move-20260101T000000-000004")
    assert old["status"] == "interrupted" and old["rows"] == 4 and "not recorded" in old["halt_reason"], old
    assert store.get_session("engage-20260101T000000-000005")["status"] == "active"
    w.stop()
    assert store.get_session("engage-20260101T000000-000005")["status"] == "interrupted"


def test_a_database_that_refuses_the_session_is_reported_once(tmp_path, monkeypatch):
    from server.persistence import StorageError
    store = Store(tmp_path)
    calls = []

    def refuse(*args):
        calls.append(args)
        raise StorageError("storage: cannot write the database: database or disk is full (free space)")

    monkeypatch.setattr(store, "add_session", refuse)
    reports: list = []
    w = writer(store, reports=reports)
    for c in range(50):
        w.records(rec(c, "park-20260101T000000-000006", "parking"))
    assert w.drain()
    assert len(calls) == 1 and len(reports) == 1 and "cannot be stored" in reports[0], reports
    assert not store.session_log_path("park-20260101T000000-000006").exists()
    w.stop()
