"""Sessions: the per-cycle log of every operating mode, browsable like runs.

Each mode command (park, engage, move, stream start) starts a session in the loop (its id
``KIND-YYYYmmddTHHMMSS-xxxxxx``); it lasts through the hold that follows until the next mode
command, a run's start, a halt (the halt cycle is its last row), a park reaching ``parked``, or a
reset. The loop hands every cycle of a session to its ``record_sink`` with ``session`` set, the
last with ``session_end`` (control_core.runtime.records.CycleRecord).

Stored like a run: a row of the ``sessions`` table (kind, started/ended unix s, the user who
commanded it, status ``active`` / ``ended`` / ``interrupted``, end state, halt reason, row count,
log bytes, log error) and ``logs/sessions/<id>.csv`` in the columns of a run's log.csv. A
session's log is bounded (``[logs] session_max_mb``): past the bound its later cycles are not
logged, once, with a journal warning and ``log_error`` saying so; a log that cannot be written
(disk full, read-only, not a directory) is reported the same way and the motion goes on. Sessions
are kept like runs (in the data directory, until it is cleared); one still active when the
console stopped is marked ``interrupted`` at the next start, and one whose last record never came
(a replaced loop process) when the next session begins.
"""
from __future__ import annotations

import csv
import io
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import files as _files
from .files import StorageError, describe

log = logging.getLogger(__name__)

__all__ = ["SESSION_SCHEMA", "SESSION_KINDS", "SESSION_STATUSES", "SessionTable", "SessionLogs"]

SESSION_KINDS = ("park", "engage", "move", "stream")
SESSION_STATUSES = ("active", "ended", "interrupted")

SESSION_SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    started REAL NOT NULL,
    ended REAL,
    user TEXT,
    status TEXT NOT NULL,
    end_state TEXT,
    halt_reason TEXT,
    rows INTEGER NOT NULL DEFAULT 0,
    log_bytes INTEGER NOT NULL DEFAULT 0,
    log_error TEXT
);
CREATE INDEX IF NOT EXISTS sessions_started ON sessions (started);
"""

_COLUMNS = ("id", "kind", "started", "ended", "user", "status", "end_state", "halt_reason", "rows", "log_bytes",
            "log_error")


class SessionTable:
    """The ``sessions`` table of `server.persistence.database.Store` (mixed into it)."""

    logs_dir: Path

    @property
    def sessions_dir(self) -> Path:
        return self.logs_dir / "sessions"

    def session_log_path(self, session_id: str) -> Path:
        return self.sessions_dir / f"{session_id}.csv"

    def add_session(self, session_id: str, kind: str, user: str | None, started: float) -> None:
        self._exec("INSERT OR IGNORE INTO sessions (id, kind, started, user, status) VALUES (?, ?, ?, ?, 'active')",
                   (session_id, kind, started, user))

    def update_session(self, session_id: str, rows: int, log_bytes: int, log_error: str | None) -> None:
        self._exec("UPDATE sessions SET rows = ?, log_bytes = ?, log_error = ? WHERE id = ?",
                   (rows, log_bytes, log_error, session_id))

    def finish_session(self, session_id: str, status: str, end_state: str | None, halt_reason: str | None,
                       rows: int, log_bytes: int, log_error: str | None, ended: float | None = None) -> None:
        if status not in SESSION_STATUSES[1:]:
            raise ValueError(f"a session ends ended or interrupted, not {status!r}")
        self._exec("UPDATE sessions SET status = ?, end_state = ?, halt_reason = ?, rows = ?, log_bytes = ?, "
                   "log_error = ?, ended = ? WHERE id = ?",
                   (status, end_state, halt_reason, rows, log_bytes, log_error,
                    time.time() if ended is None else ended, session_id))

    @staticmethod
    def _session(row) -> dict:
        return {k: row[k] for k in _COLUMNS}

    def get_session(self, session_id: str) -> dict | None:
        row = self._one("SELECT * FROM sessions WHERE id = ?", (session_id,))
        return None if row is None else self._session(row)

    def list_sessions(self, limit: int = -1, offset: int = 0) -> list[dict]:
        """Newest first; at most `limit` (-1: all) after skipping `offset`."""
        return [self._session(r) for r in self._all(
            "SELECT * FROM sessions ORDER BY started DESC, rowid DESC LIMIT ? OFFSET ?", (limit, offset))]

    def count_sessions(self) -> int:
        return int(self._one("SELECT COUNT(*) AS n FROM sessions")["n"])

    def recover_sessions(self) -> list[str]:
        """At start: a session still active was cut off by the console's end; mark it
        ``interrupted``, ended at its log's last flush, its log cut after the last complete row."""
        rows = self._all("SELECT id, started FROM sessions WHERE status = 'active'")
        for r in rows:
            path = self.session_log_path(r["id"])
            try:
                _files.truncate_partial_row(path)
                ended = path.stat().st_mtime
            except OSError:
                ended = r["started"]
            self._exec("UPDATE sessions SET status = 'interrupted', ended = ?, halt_reason = COALESCE(halt_reason, ?)"
                       " WHERE id = ?", (ended, "console process ended during the session", r["id"]))
        return [r["id"] for r in rows]


@dataclass
class _Open:
    """A session being logged."""

    id: str
    fh: Any = None
    rows: int = 0
    bytes: int = 0
    last_cycle: int | None = None
    last_state: str | None = None
    error: str | None = None      # why its later cycles are not logged (bound reached, unwritable)
    updated: float = 0.0


class SessionLogs:
    """The sessions' logs, written in the run log writer's thread (`server.persistence.writer`).

    store : the Store. header : the log's first line. max_bytes : the bound of one session's log.
    user_of(kind) : who commanded the last command of that kind (None when unknown).
    report(message, data) : a journal warning (the bound reached, a log that cannot be written).
    update_s : how often an open session's row count is stored, s.
    """

    def __init__(self, store, header: str, max_bytes: int, user_of: Callable[[str], str | None] | None = None,
                 report: Callable[[str, dict], None] | None = None, update_s: float = 1.0):
        self.store = store
        self.header = header
        self.max_bytes = int(max_bytes)
        self.user_of = user_of or (lambda kind: None)
        self.report = report or (lambda message, data: None)
        self.update_s = update_s
        self._open: dict[str, _Open] = {}
        self._closed: set[str] = set()

    @staticmethod
    def kind_of(session_id: str) -> str:
        return session_id.split("-", 1)[0]

    def write(self, record) -> None:
        sid = record.session
        if sid in self._closed:
            return
        s = self._open.get(sid)
        if s is None:
            self._orphans()
            s = self._open[sid] = self._begin(sid)
        # A session ended by the next command gets its last record again, marked: no second row.
        if not (record.session_end and record.cycle == s.last_cycle):
            self._append(s, record.row)
        s.last_cycle, s.last_state = record.cycle, record.state
        if record.session_end:
            self._finish(s, "ended", record.state, record.halt_reason if record.state == "halted" else None)
        elif time.monotonic() - s.updated >= self.update_s:
            s.updated = time.monotonic()
            self.store.update_session(s.id, s.rows, s.bytes, s.error)

    def _begin(self, sid: str) -> _Open:
        kind = self.kind_of(sid)
        try:
            user = self.user_of(kind)
        except Exception:
            user = None
        s = _Open(sid, updated=time.monotonic())
        try:
            self.store.add_session(sid, kind, user, time.time())
        except StorageError as exc:   # the database full or read-only: reported, the motion goes on
            self._stop(s, f"the session cannot be stored ({exc}); its cycles are not logged")
            return s
        try:
            self.store.sessions_dir.mkdir(parents=True, exist_ok=True)
            s.fh = _files.open_log(self.store.session_log_path(sid), "w")
            s.fh.write(self.header + "\n")
            s.bytes = len(self.header) + 1
        except OSError as exc:
            self._stop(s, f"the session log cannot be written ({describe(exc)}); its cycles are not logged")
        return s

    def _append(self, s: _Open, row) -> None:
        if s.error is not None:
            return
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(row)
        text = buf.getvalue()
        if s.bytes + len(text) > self.max_bytes:
            self._stop(s, f"the session log reached its bound of {self.max_bytes / 1e6:g} MB "
                          f"([logs] session_max_mb) after {s.rows} rows; later cycles are not logged")
            return
        try:
            s.fh.write(text)
        except OSError as exc:
            self._stop(s, f"the session log cannot be written ({describe(exc)}); later cycles are not logged")
            return
        s.rows += 1
        s.bytes += len(text)

    def _stop(self, s: _Open, reason: str) -> None:
        """The session's later cycles are not logged: its file closed, reported once."""
        s.error = reason
        self._close_file(s)
        log.warning("session %s: %s", s.id, reason)
        try:
            self.report(f"session {s.id}: {reason}", {"session": s.id, "rows": s.rows, "log_bytes": s.bytes,
                                                     "max_bytes": self.max_bytes})
        except Exception:
            log.exception("session log: the report failed")

    def _close_file(self, s: _Open) -> None:
        fh, s.fh = s.fh, None
        if fh is not None:
            try:
                fh.close()
            except OSError as exc:
                if s.error is None:
                    s.error = f"the session log cannot be written ({describe(exc)})"

    def _finish(self, s: _Open, status: str, end_state: str | None, halt_reason: str | None) -> None:
        self._open.pop(s.id, None)
        self._closed.add(s.id)
        self._close_file(s)
        self.store.finish_session(s.id, status, end_state, halt_reason, s.rows, s.bytes, s.error)

    def _orphans(self) -> None:
        """A new session begins while another never got its last record (the loop process was
        replaced, or its end was lost): that one is interrupted, ended at its last cycle."""
        for s in list(self._open.values()):
            log.warning("session %s: no last record before the next session; marked interrupted", s.id)
            self._finish(s, "interrupted", s.last_state, "the session's end was not recorded (the loop was "
                                                         "restarted or its last record lost)")

    def flush(self) -> None:
        for s in list(self._open.values()):
            if s.fh is not None:
                try:
                    s.fh.flush()
                except OSError as exc:
                    self._stop(s, f"the session log cannot be written ({describe(exc)}); later cycles are not logged")

    def close_all(self) -> None:
        """The writer stops (the console ends): every open session is interrupted."""
        for s in list(self._open.values()):
            try:
                self._finish(s, "interrupted", s.last_state, "console stopped during the session")
            except Exception as exc:
                log.error("session %s: cannot store its end: %s", s.id, exc)
