"""The loop's cycle records to the per-cycle logs: `RecordQueue` (the loop's ``record_sink``)
and `RunLogWriter` (its own thread: runs' logs and statuses, and the sessions' logs through
`server.persistence.sessions.SessionLogs`)."""
from __future__ import annotations

import csv
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from . import files as _files
from .database import Store
from .files import describe
from .sessions import SessionLogs

log = logging.getLogger(__name__)

class RecordQueue:
    """The loop's ``record_sink``: called in the loop thread once per cycle, it only puts the
    record of an active run or of a session on an unbounded queue (no I/O, no lock anyone else
    holds long)."""

    def __init__(self) -> None:
        self.queue: queue.SimpleQueue = queue.SimpleQueue()

    def __call__(self, record) -> None:
        if record.run_id is not None or getattr(record, "session", None) is not None:
            self.queue.put(record)


class RunLogWriter:
    """Writes the loop's cycle records to the per-run CSV logs and follows each run's status.

    It consumes the records of a `RecordQueue` (the loop's ``record_sink``). Its thread appends the rows,
    flushes at least every ``flush_s`` (a process killed loses at most that much of a log), updates
    the run's status in the store when the logged state changes, and closes the run when its state
    becomes ``done`` or ``halted`` (that row, the halt cycle itself, is the last one written),
    storing the metrics that terminal record carries (its ``run_end``; ``metrics_for(run_id)``
    for a record without one).

    A log that cannot be written (disk full, read-only, I/O error) is reported once per run to
    ``on_failure(run_id, reason)`` (the console halts the run) and logged once; the run's later
    rows are dropped, but its record is still closed when its terminal state arrives. Every
    failure of the store is logged at most once per ``log_repeat_s`` with a count of repeats.
    The records of a session (an operating mode's cycles) go to ``sessions``
    (`server.persistence.sessions.SessionLogs`), never to a run's log.
    """

    def __init__(self, store: Store, columns: Iterable[str], metrics_for: Callable[[str], dict | None],
                 halt_reason: Callable[[], str | None], records: RecordQueue | None = None,
                 flush_s: float = 0.05, on_failure: Callable[[str, str], None] | None = None,
                 log_repeat_s: float = 10.0, sessions: SessionLogs | None = None):
        self.store = store
        self.columns = tuple(columns)
        self.header = ",".join(self.columns)
        self._state_index = self.columns.index("state")
        self._metrics_for = metrics_for
        self._halt_reason = halt_reason
        self.flush_s = flush_s
        self.on_failure = on_failure
        self.records = records if records is not None else RecordQueue()
        self._queue = self.records.queue
        self._files: dict[str, tuple[Any, Any]] = {}
        self._status: dict[str, str] = {}
        self._closed: set[str] = set()
        self._failed: dict[str, str] = {}
        self._log_repeat_s = log_repeat_s
        self.sessions = sessions
        self._last_error: dict[str, list] = {}   # kind -> [time of the last line, repeats since]
        self._thread = threading.Thread(target=self._run, name="run-log-writer", daemon=True)

    @property
    def failed(self) -> dict[str, str]:
        """Runs whose log could not be written: {run id: reason}."""
        return dict(self._failed)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Write what is queued, flush and close every log, end the thread."""
        self._queue.put(_STOP)
        self._thread.join(timeout)

    def drain(self, timeout: float = 2.0) -> bool:
        """Wait until every record queued so far is written and flushed."""
        done = threading.Event()
        self._queue.put(done)
        return done.wait(timeout)

    def _error(self, kind: str, msg: str, *args) -> None:
        """Log a failure once, then at most once per log_repeat_s with the count of repeats."""
        now = time.monotonic()
        entry = self._last_error.get(kind)
        if entry is None:
            self._last_error[kind] = [now, 0]
            log.error(msg, *args)
            return
        entry[1] += 1
        if now - entry[0] >= self._log_repeat_s:
            log.error(msg + " (%d more times in the last %.0f s)", *args, entry[1], now - entry[0])
            entry[0], entry[1] = now, 0

    def _open(self, run_id: str):
        fh = _files.open_log(self.store.log_path(run_id), "a")
        if fh.tell() == 0:
            fh.write(self.header + "\n")
        return fh, csv.writer(fh, lineterminator="\n")

    def _fail(self, run_id: str, exc: BaseException) -> None:
        """The log of `run_id` cannot be written: drop its file, report once."""
        entry = self._files.pop(run_id, None)
        if entry is not None:
            try:
                entry[0].close()
            except OSError:
                pass   # the buffered rows cannot be written either
        if run_id in self._failed:
            return
        reason = f"the run log cannot be written ({describe(exc)})"
        self._failed[run_id] = reason
        self._error(f"log:{run_id}", "run %s: %s; the run is halted and its later rows dropped", run_id, reason)
        if self.on_failure is not None:
            try:
                self.on_failure(run_id, reason)
            except Exception:
                log.exception("run log writer: on_failure callback failed")

    def _write(self, record) -> None:
        if getattr(record, "session", None) is not None:   # a mode's cycle, never a run's
            if self.sessions is not None:
                self.sessions.write(record)
            return
        run_id = record.run_id
        if run_id in self._closed:
            return
        row = record.row
        if run_id not in self._failed:
            try:
                entry = self._files.get(run_id)
                if entry is None:
                    entry = self._files[run_id] = self._open(run_id)
                entry[1].writerow(row)
            except OSError as exc:
                self._fail(run_id, exc)
        state = row[self._state_index]
        if state != self._status.get(run_id):
            self._status[run_id] = state
            if state in ("done", "halted"):
                self._close(run_id, state, getattr(record, "run_end", None))
            else:
                self.store.set_run_status(run_id, state)

    def _close(self, run_id: str, state: str, end=None) -> None:
        """The run's terminal row was written: close its log and store its end. `end` is the run's
        end the terminal record carries (status, metrics, halt reason); a record without one gets
        the metrics ``metrics_for`` knows at that moment."""
        entry = self._files.pop(run_id, None)
        self._closed.add(run_id)
        if entry is not None:
            try:
                entry[0].close()
            except OSError as exc:
                self._fail(run_id, exc)
        if end is not None:
            metrics = end.metrics
            reason = (end.halt_reason or self._halt_reason()) if state == "halted" else None
        else:
            metrics = self._metrics_for(run_id)
            reason = self._halt_reason() if state == "halted" else None
        if run_id in self._failed and metrics is not None:
            metrics = {**metrics, "log_error": self._failed[run_id]}
        self.store.finish_run(run_id, state, metrics, reason)

    def _flush(self) -> None:
        if self.sessions is not None:
            self.sessions.flush()
        for run_id, (fh, _) in list(self._files.items()):
            try:
                fh.flush()
            except OSError as exc:
                self._fail(run_id, exc)

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_s
        while True:
            try:
                item = self._queue.get(timeout=max(0.0, next_flush - time.monotonic()))
            except queue.Empty:
                item = None
            try:
                if item is _STOP:
                    break
                if isinstance(item, threading.Event):
                    self._flush()
                    item.set()
                elif item is not None:
                    self._write(item)
                if time.monotonic() >= next_flush:
                    self._flush()
                    next_flush = time.monotonic() + self.flush_s
            except Exception as exc:  # one bad record or a failing store must not end the logging of later cycles
                self._error(type(exc).__name__, "run log writer: %s", exc)
        self._flush()
        if self.sessions is not None:
            self.sessions.close_all()
        for fh, _ in self._files.values():
            try:
                fh.close()
            except OSError:
                pass
        self._files.clear()


_STOP = object()
