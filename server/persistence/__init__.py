"""Persistence of the console (SQLite from the standard library, per-cycle CSV logs).

- `database`: the `Store` (trajectories, runs, experiments, the event journal, what is in force,
  and the sessions' table from `sessions`);
- `files`: `StorageError`, the one place logs are opened, reading a log up to its last complete row;
- `writer`: `RecordQueue` (the loop's ``record_sink``) and `RunLogWriter` (the logs' thread);
- `sessions`: every operating mode's per-cycle log (`SessionLogs`), browsable like runs.
"""
from __future__ import annotations

from .database import (ACTIVE_STATUSES, EXPERIMENT_STATUSES, FINAL_STATUSES, LOG_EXTRA_S, LOG_RATE_HZ,
                       LOG_ROW_BYTES, MIN_FREE_BYTES, Store)
from .files import (FILE_MODE, LOG_CHUNK_BYTES, StorageError, complete_rows_size, last_logged_time, make_private,
                    open_complete_rows, open_log, read_complete_rows, storage_error, to_jsonable,
                    truncate_partial_row)
from .sessions import SESSION_KINDS, SESSION_STATUSES, SessionLogs
from .writer import RecordQueue, RunLogWriter

__all__ = ["ACTIVE_STATUSES", "EXPERIMENT_STATUSES", "FINAL_STATUSES", "LOG_EXTRA_S", "LOG_RATE_HZ", "LOG_ROW_BYTES",
           "MIN_FREE_BYTES", "Store", "FILE_MODE", "LOG_CHUNK_BYTES", "StorageError", "complete_rows_size",
           "last_logged_time", "make_private", "open_complete_rows", "open_log", "read_complete_rows",
           "storage_error", "to_jsonable", "truncate_partial_row", "SESSION_KINDS", "SESSION_STATUSES",
           "SessionLogs", "RecordQueue", "RunLogWriter"]
