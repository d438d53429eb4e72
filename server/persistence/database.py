"""The console's database: trajectories with their last safety check, runs with their status,
spec and metrics (SQLite from the standard library), and each run's per-cycle log as a CSV file.

Layout of the data directory::

    console.sqlite3        trajectories, runs, experiments, sessions, the event journal, and the
                           payload and thresholds last accepted (restored at the next start)
    logs/<run id>.csv      one row per control cycle, columns control_core.runtime.loop.LOG_COLUMNS
    logs/sessions/<id>.csv the same, one per operating mode's session (server/persistence/sessions.py)
    experiments/<id>/      an experiment's logs, figures and report.json (server/operation/experiments.py)

The per-cycle rows come from the loop's ``record_sink`` (called in the loop thread, so it only
appends to a queue); `RunLogWriter` (server/persistence/writer.py) writes them in its own thread and flushes at least every
``flush_s`` seconds (0.05 s), so a process that dies loses at most that much of a log. On the next
start `Store.recover()` marks the run that was active as ``interrupted`` (ended at its log's last
flush) and cuts its log after the last complete row; `Store.recover_experiments()` marks an
experiment that was computing ``interrupted``.

Storage faults are `StorageError` (507 at the edge for a full or read-only data directory, 503
when the database cannot be used at all), never a raw OSError or sqlite3 error: a data directory
that cannot be written at start refuses the store (``serve`` exits with status 2 and the reason),
a run whose log cannot be created is refused before anything moves, and a log that stops being
writable mid-run is reported once to ``on_failure`` (the console halts the run) while the run's
record is still closed when the loop ends it.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import sqlite3
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from control_core.runtime.loop import RUN_STATES
from control_core.runtime.states import RUN_STATUSES

from . import files as _files
from .files import (FILE_MODE, StorageError, dumps as _dumps, last_logged_time, make_private, storage_error,
                    truncate_partial_row)
from .sessions import SESSION_SCHEMA, SessionTable

log = logging.getLogger(__name__)

#: A run's statuses while it is active, and once it ended (the core's run states and statuses).
ACTIVE_STATUSES = RUN_STATES
FINAL_STATUSES = tuple(s for s in RUN_STATUSES if s not in RUN_STATES)
EXPERIMENT_STATUSES = ("computing", "done", "failed", "interrupted")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS trajectories (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    created REAL NOT NULL,
    duration REAL NOT NULL,
    samples INTEGER NOT NULL,
    document TEXT NOT NULL,
    check_report TEXT NOT NULL,
    check_ok INTEGER NOT NULL,
    checked REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    trajectory_id TEXT NOT NULL,
    created REAL NOT NULL,
    ended REAL,
    status TEXT NOT NULL,
    halt_reason TEXT,
    spec TEXT NOT NULL,
    metrics TEXT
);
CREATE INDEX IF NOT EXISTS runs_created ON runs (created);
CREATE INDEX IF NOT EXISTS trajectories_created ON trajectories (created);
CREATE TABLE IF NOT EXISTS experiments (
    id TEXT PRIMARY KEY,
    number INTEGER NOT NULL,
    plant TEXT NOT NULL,
    seed INTEGER,
    status TEXT NOT NULL,
    created REAL NOT NULL,
    finished REAL,
    error TEXT,
    report TEXT,
    files TEXT
);
CREATE INDEX IF NOT EXISTS experiments_created ON experiments (created);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    time REAL NOT NULL,
    kind TEXT NOT NULL,
    source TEXT NOT NULL,
    message TEXT NOT NULL,
    data TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS events_kind ON events (kind, id);
CREATE INDEX IF NOT EXISTS events_time ON events (time);
CREATE TABLE IF NOT EXISTS in_force (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL,
    updated REAL NOT NULL
);
"""


#: A run is refused when the data directory has less free space than its log needs plus this, bytes.
MIN_FREE_BYTES = 8 * 1024 * 1024
#: Bytes of one log row (about 450 in practice) and cycles per second assumed to size a run's log.
LOG_ROW_BYTES = 600
LOG_RATE_HZ = 100.0
#: Seconds of initial test and homing assumed before the trajectory in that estimate.
LOG_EXTRA_S = 30.0


class Store(SessionTable):
    """SQLite store, safe to use from several threads (one connection behind a lock)."""

    def __init__(self, data_dir: str | Path, min_free_bytes: int = MIN_FREE_BYTES, log_header: str | None = None):
        """Open (or create) the store in `data_dir`, checking that both the database and the logs
        directory can be written. StorageError (with the reason) when they cannot.

        min_free_bytes : reserve of free space a run needs beyond its log's estimate, bytes.
        log_header : the first line of every run log (default: control_core.runtime.loop.LOG_COLUMNS).
        """
        if log_header is None:
            from control_core.runtime.loop import LOG_COLUMNS
            log_header = ",".join(LOG_COLUMNS)
        self.log_header = log_header
        self.data_dir = Path(data_dir)
        self.logs_dir = self.data_dir / "logs"
        self.experiments_dir = self.data_dir / "experiments"
        self.min_free_bytes = min_free_bytes
        self._lock = threading.Lock()
        self._db = None
        try:
            self.logs_dir.mkdir(parents=True, exist_ok=True)
            probe = self.logs_dir / ".write-probe"
            with open(probe, "w") as fh:
                fh.write("probe\n")
                fh.flush()
                os.fsync(fh.fileno())
            probe.unlink()
            db_path = self.data_dir / "console.sqlite3"
            # Owner only; SQLite gives its -wal and -shm files the database's mode.
            os.close(os.open(db_path, os.O_WRONLY | os.O_CREAT, FILE_MODE))
            for path in (db_path, db_path.with_name(db_path.name + "-wal"), db_path.with_name(db_path.name + "-shm")):
                make_private(path)
            self._db = sqlite3.connect(db_path, check_same_thread=False, isolation_level=None)
            self._db.row_factory = sqlite3.Row
            with self._lock:
                self._db.execute("PRAGMA journal_mode=WAL")
                self._db.execute("PRAGMA synchronous=NORMAL")
                self._db.executescript(_SCHEMA + SESSION_SCHEMA)
                # The database must take writes, not only open: take the write lock once.
                self._db.execute("BEGIN IMMEDIATE")
                self._db.execute("CREATE TABLE IF NOT EXISTS write_probe (x INTEGER)")
                self._db.execute("INSERT INTO write_probe VALUES (1)")
                self._db.execute("ROLLBACK")
        except (OSError, sqlite3.Error) as exc:
            if self._db is not None:
                try:
                    self._db.close()
                except sqlite3.Error:
                    pass
            raise storage_error(f"use the data directory {self.data_dir}", exc) from None

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _exec(self, sql: str, args: Iterable = ()) -> sqlite3.Cursor:
        try:
            with self._lock:
                return self._db.execute(sql, tuple(args))
        except sqlite3.Error as exc:
            raise storage_error(f"write the database in {self.data_dir}", exc) from None

    def _one(self, sql: str, args: Iterable = ()) -> sqlite3.Row | None:
        try:
            with self._lock:
                return self._db.execute(sql, tuple(args)).fetchone()
        except sqlite3.Error as exc:
            raise storage_error(f"read the database in {self.data_dir}", exc) from None

    def _all(self, sql: str, args: Iterable = ()) -> list[sqlite3.Row]:
        try:
            with self._lock:
                return self._db.execute(sql, tuple(args)).fetchall()
        except sqlite3.Error as exc:
            raise storage_error(f"read the database in {self.data_dir}", exc) from None

    def free_bytes(self) -> int | None:
        """Free space in the data directory, bytes (None when it cannot be told)."""
        try:
            return shutil.disk_usage(self.data_dir).free
        except OSError:
            return None

    # --- trajectories ------------------------------------------------------------------------

    def add_trajectory(self, traj_id: str, name: str, document: dict, duration: float, samples: int,
                       check: dict) -> None:
        """Store a validated trajectory document (degrees, docs/API.md form) with its safety report."""
        now = time.time()
        self._exec(
            "INSERT INTO trajectories (id, name, created, duration, samples, document, check_report,"
            " check_ok, checked) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (traj_id, name, now, duration, samples, _dumps(document), _dumps(check), int(bool(check["ok"])), now))

    def update_check(self, traj_id: str, check: dict) -> None:
        """Replace a trajectory's last safety report (kept as it is when the new one is the same)."""
        text = _dumps(check)
        self._exec("UPDATE trajectories SET check_report = ?, check_ok = ?, checked = ? "
                   "WHERE id = ? AND check_report != ?",
                   (text, int(bool(check["ok"])), time.time(), traj_id, text))

    def get_trajectory(self, traj_id: str) -> dict | None:
        row = self._one("SELECT * FROM trajectories WHERE id = ?", (traj_id,))
        if row is None:
            return None
        return {"id": row["id"], "name": row["name"], "created": row["created"], "duration": row["duration"],
                "samples": row["samples"], "document": json.loads(row["document"]),
                "check": json.loads(row["check_report"]), "check_ok": bool(row["check_ok"]),
                "checked": row["checked"]}

    def list_trajectories(self, limit: int = -1, offset: int = 0) -> list[dict]:
        """Newest first, without documents or reports; at most `limit` (-1: all) after skipping
        `offset`."""
        rows = self._all("SELECT id, name, created, duration, samples, check_ok, checked FROM trajectories"
                         " ORDER BY created DESC, rowid DESC LIMIT ? OFFSET ?", (limit, offset))
        return [{"id": r["id"], "name": r["name"], "created": r["created"], "duration": r["duration"],
                 "samples": r["samples"], "check_ok": bool(r["check_ok"]), "checked": r["checked"]}
                for r in rows]

    # --- runs ---------------------------------------------------------------------------------

    def add_run(self, run_id: str, trajectory_id: str, spec: dict, status: str = "initial_test") -> None:
        """Record a run about to start and create its log (its header line), so that a run whose log cannot be written is refused before anything moves: StorageError
        when the data directory lacks the space the log needs (estimated from the trajectory's
        duration) or cannot be written."""
        free = self.free_bytes()
        row = self._one("SELECT duration FROM trajectories WHERE id = ?", (trajectory_id,))
        duration = float(row["duration"]) if row is not None else 0.0
        needed = int((duration + LOG_EXTRA_S) * LOG_RATE_HZ * LOG_ROW_BYTES) + self.min_free_bytes
        if free is not None and free < needed:
            raise StorageError(f"storage: the data directory {self.data_dir} has {free / 1e6:.1f} MB free, "
                               f"a run of this trajectory needs {needed / 1e6:.1f} MB for its log and the "
                               f"reserve: free space, then start the run again")
        path = self.log_path(run_id)
        try:
            with _files.open_log(path, "w") as fh:
                fh.write(self.log_header + "\n")
                fh.flush()
        except OSError as exc:
            path.unlink(missing_ok=True)
            raise storage_error(f"create the run log {path.name}", exc) from None
        try:
            self._exec("INSERT INTO runs (id, trajectory_id, created, status, spec) VALUES (?, ?, ?, ?, ?)",
                       (run_id, trajectory_id, time.time(), status, _dumps(spec)))
        except StorageError:
            path.unlink(missing_ok=True)
            raise

    def delete_run(self, run_id: str) -> None:
        """Remove a run the loop refused to start (nothing of it ran)."""
        self._exec("DELETE FROM runs WHERE id = ?", (run_id,))
        try:
            self.log_path(run_id).unlink(missing_ok=True)
        except OSError as exc:
            log.warning("run %s: cannot remove its empty log: %s", run_id, exc)

    def set_run_status(self, run_id: str, status: str) -> None:
        self._exec("UPDATE runs SET status = ? WHERE id = ?", (status, run_id))

    def finish_run(self, run_id: str, status: str, metrics: dict | None, halt_reason: str | None) -> None:
        self._exec("UPDATE runs SET status = ?, metrics = ?, halt_reason = ?, ended = ? WHERE id = ?",
                   (status, None if metrics is None else _dumps(metrics), halt_reason, time.time(), run_id))

    def set_run_metrics(self, run_id: str, metrics: dict) -> None:
        self._exec("UPDATE runs SET metrics = ? WHERE id = ?", (_dumps(metrics), run_id))

    @staticmethod
    def _run(row: sqlite3.Row) -> dict:
        spec = json.loads(row["spec"])
        return {"id": row["id"], "trajectory_id": row["trajectory_id"], "status": row["status"],
                "created": row["created"], "ended": row["ended"], "halt_reason": row["halt_reason"],
                "controller": spec.get("controller"), "gain": spec.get("gain"), "tau": spec.get("tau"),
                "feedforward": bool(spec.get("feedforward", False)), "calibration_id": spec.get("calibration_id"),
                "spec": spec, "metrics": json.loads(row["metrics"]) if row["metrics"] else None}

    def get_run(self, run_id: str) -> dict | None:
        row = self._one("SELECT * FROM runs WHERE id = ?", (run_id,))
        return None if row is None else self._run(row)

    def list_runs(self, limit: int = -1, offset: int = 0) -> list[dict]:
        """Newest first; at most `limit` (-1: all) after skipping `offset`."""
        return [self._run(r) for r in self._all("SELECT * FROM runs ORDER BY created DESC, rowid DESC LIMIT ? OFFSET ?",
                                                (limit, offset))]

    def count(self, table: str) -> int:
        """Rows of one of the listed tables (trajectories, runs, experiments, sessions)."""
        if table not in ("trajectories", "runs", "experiments", "sessions"):
            raise ValueError(f"no listed table {table!r}")
        return int(self._one(f"SELECT COUNT(*) AS n FROM {table}")["n"])

    def log_path(self, run_id: str) -> Path:
        return self.logs_dir / f"{run_id}.csv"

    def recover(self) -> list[str]:
        """At start: every run still marked active was cut off by a dying process; mark it
        ``interrupted``, ended at its log's last flush (the file's modification time), and cut
        its log after the last complete row. Returns their ids."""
        marks = ",".join("?" * len(ACTIVE_STATUSES))
        rows = self._all(f"SELECT id, created FROM runs WHERE status IN ({marks})", ACTIVE_STATUSES)
        ids = [r["id"] for r in rows]
        for r in rows:
            run_id, path = r["id"], self.log_path(r["id"])
            try:
                truncate_partial_row(path)
            except OSError as exc:
                log.error("run %s: cannot cut the log after its last complete row: %s", run_id, exc)
            try:
                ended = path.stat().st_mtime
            except OSError:
                ended = r["created"]
            last_t = last_logged_time(path)
            where = f" (its log ends at t = {last_t:.2f} s)" if last_t is not None else ""
            self._exec("UPDATE runs SET status = ?, halt_reason = ?, ended = ? WHERE id = ?",
                       ("interrupted", f"console process ended during the run{where}", ended, run_id))
            log.warning("run %s was active when the console stopped: marked interrupted%s", run_id, where)
        return ids


    # --- what is in force (server/operation/in_force.py) ------------------------------------------------

    def save_in_force(self, key: str, value: dict) -> None:
        """Keep the last accepted value of `key` ("payload", "thresholds") for the next start."""
        self._exec("INSERT INTO in_force (key, value, updated) VALUES (?, ?, ?) "
                   "ON CONFLICT(key) DO UPDATE SET value = excluded.value, updated = excluded.updated",
                   (key, _dumps(value), time.time()))

    def load_in_force(self, key: str) -> tuple[Any, float] | None:
        """(the stored value of `key`, unix time it was stored) or None when none is stored.
        The value is whatever JSON the row holds (ValueError when it is not JSON): the caller
        validates it."""
        row = self._one("SELECT value, updated FROM in_force WHERE key = ?", (key,))
        if row is None:
            return None
        return json.loads(row["value"]), row["updated"]

    def forget_in_force(self, key: str) -> None:
        """Drop the stored value of `key`: the default is in force."""
        self._exec("DELETE FROM in_force WHERE key = ?", (key,))

    # --- event journal (server/persistence/journal.py) ----------------------------------------------------

    def add_events(self, rows: list[tuple[float, str, str, str, str]]) -> None:
        """Append journal events: (time unix s, kind, source, message, data as JSON text)."""
        with self._lock:
            self._db.execute("BEGIN")
            try:
                self._db.executemany("INSERT INTO events (time, kind, source, message, data) VALUES (?, ?, ?, ?, ?)",
                                     rows)
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    @staticmethod
    def _event_filter(kinds, since, after_id, before_id) -> tuple[str, list]:
        where, args = [], []
        if kinds:
            where.append(f"kind IN ({','.join('?' * len(kinds))})")
            args.extend(kinds)
        if since is not None:
            where.append("time >= ?")
            args.append(since)
        if after_id is not None:
            where.append("id > ?")
            args.append(after_id)
        if before_id is not None:
            where.append("id < ?")
            args.append(before_id)
        return (" WHERE " + " AND ".join(where) if where else ""), args

    def list_events(self, kinds: tuple[str, ...] | None = None, since: float | None = None,
                    after_id: int | None = None, limit: int = 100, before_id: int | None = None) -> list[dict]:
        """Journal events, newest first: of these kinds, at or after ``since`` (unix s), with an
        id above ``after_id`` and below ``before_id``; at most ``limit``."""
        where, args = self._event_filter(kinds, since, after_id, before_id)
        rows = self._all("SELECT * FROM events" + where + " ORDER BY id DESC LIMIT ?", (*args, limit))
        return [{"id": r["id"], "time": r["time"], "kind": r["kind"], "source": r["source"],
                 "message": r["message"], "data": json.loads(r["data"])} for r in rows]

    def prune_events(self, keep: int) -> None:
        """Keep only the newest ``keep`` journal events."""
        self._exec("DELETE FROM events WHERE id <= (SELECT MAX(id) FROM events) - ?", (keep,))

    # --- experiments --------------------------------------------------------------------------

    def add_experiment(self, exp_id: str, number: int, plant: str, seed: int | None) -> None:
        """A new experiment, computing (server/operation/experiments.py)."""
        self._exec("INSERT INTO experiments (id, number, plant, seed, status, created) VALUES (?, ?, ?, ?, ?, ?)",
                   (exp_id, number, plant, seed, "computing", time.time()))

    def finish_experiment(self, exp_id: str, status: str, report: dict | None = None,
                          files: list[str] | None = None, error: str | None = None) -> None:
        """Its end: ``done`` with its report and the names of its files, else ``failed`` or
        ``interrupted`` with the reason."""
        if status not in EXPERIMENT_STATUSES[1:]:
            raise ValueError(f"an experiment ends done, failed or interrupted, not {status!r}")
        self._exec("UPDATE experiments SET status = ?, finished = ?, error = ?, report = ?, files = ? WHERE id = ?",
                   (status, time.time(), error, None if report is None else _dumps(report),
                    None if files is None else _dumps(files), exp_id))

    @staticmethod
    def _experiment(row: sqlite3.Row) -> dict:
        return {"id": row["id"], "number": row["number"], "plant": row["plant"], "seed": row["seed"],
                "status": row["status"], "created": row["created"], "finished": row["finished"],
                "error": row["error"], "report": json.loads(row["report"]) if row["report"] else None,
                "files": json.loads(row["files"]) if row["files"] else []}

    def get_experiment(self, exp_id: str) -> dict | None:
        row = self._one("SELECT * FROM experiments WHERE id = ?", (exp_id,))
        return None if row is None else self._experiment(row)

    def list_experiments(self, limit: int = -1, offset: int = 0) -> list[dict]:
        """Newest first; at most `limit` (-1: all) after skipping `offset`."""
        return [self._experiment(r) for r in self._all(
            "SELECT * FROM experiments ORDER BY created DESC, rowid DESC LIMIT ? OFFSET ?", (limit, offset))]

    def experiment_dir(self, exp_id: str) -> Path:
        """Directory of an experiment's files (ids are the console's own, never a client's text)."""
        return self.experiments_dir / exp_id

    def recover_experiments(self) -> list[str]:
        """At start: an experiment still marked computing was cut off by a dying process; mark it
        ``interrupted``. Returns their ids."""
        ids = [r["id"] for r in self._all("SELECT id FROM experiments WHERE status = 'computing'")]
        for exp_id in ids:
            self.finish_experiment(exp_id, "interrupted", error="console process ended during the experiment")
            log.warning("experiment %s was computing when the console stopped: marked interrupted", exp_id)
        return ids
