"""Files of the store: its errors (`StorageError`), the one place logs are opened (`open_log`,
owner-only files), JSON values from what the core returns, and reading a per-cycle log up to its
last complete row (recovery, downloads in bounded chunks)."""
from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

_FULL_OR_READ_ONLY = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG}


class StorageError(OSError):
    """The data directory cannot be written (``status`` 507: full, read-only, no permission) or
    the database cannot be used at all (503). The message says which and what to do."""

    def __init__(self, message: str, status: int = 507):
        super().__init__(message)
        self.status = status

    def __str__(self) -> str:
        return self.args[0]


def describe(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror + (f": {exc.filename}" if exc.filename else "")
    return str(exc) or type(exc).__name__


def storage_error(what: str, exc: BaseException) -> StorageError:
    """A StorageError for `exc` raised while doing `what`: 507 for a full or read-only directory
    (ENOSPC, EROFS, EACCES, ... or SQLite's "disk is full" / "readonly database"), else 503."""
    if isinstance(exc, StorageError):
        return exc
    text = str(exc).lower()
    full = (isinstance(exc, OSError) and exc.errno in _FULL_OR_READ_ONLY) or any(
        w in text for w in ("full", "readonly", "read-only", "permission", "unable to open"))
    hint = ("free space in the data directory or make it writable" if full
            else "check the data directory and the console's log")
    return StorageError(f"storage: cannot {what}: {describe(exc)} ({hint})", 507 if full else 503)


def open_log(path: Path, mode: str = "a"):
    """Open a run log (text, newline="", 64 kB buffer; a new one readable by its owner only). The
    one place logs are opened."""
    return open(path, mode, newline="", buffering=1 << 16, opener=_private_opener)


#: Mode of the files the store creates (the database, logs): its owner only.
FILE_MODE = 0o600


def _private_opener(path, flags: int) -> int:
    return os.open(path, flags, FILE_MODE)


def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a reader sees the old or the new file, never a part
    (a temporary file beside it, fsynced, then renamed), readable by its owner only. OSError on
    failure; the temporary file is removed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def make_private(path: Path) -> None:
    """The file `path` readable and writable by its owner only (when it exists)."""
    try:
        if path.stat().st_mode & 0o077:
            path.chmod(FILE_MODE)
    except FileNotFoundError:
        pass


def to_jsonable(obj: Any) -> Any:
    """Plain JSON values from what the core returns: numpy scalars and arrays become numbers and
    lists, NaN and infinities become None (strict JSON has no such literals)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (np.ndarray, np.generic)):
        return to_jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj: Any) -> str:
    return json.dumps(to_jsonable(obj), allow_nan=False, separators=(",", ":"))


def truncate_partial_row(path: Path) -> None:
    """Cut a CSV file after its last newline (a row half-written when the process died)."""
    try:
        with open(path, "rb+") as fh:
            data = fh.read()
            end = data.rfind(b"\n") + 1
            if end != len(data):
                fh.truncate(end)
    except FileNotFoundError:
        pass


def last_logged_time(path: Path) -> float | None:
    """The trajectory time t (s) of a log's last complete row; None without one."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 8192))
            tail = fh.read()
    except OSError:
        return None
    lines = [ln for ln in tail.split(b"\n")[:-1] if ln]
    if not lines:
        return None
    try:
        return float(lines[-1].split(b",", 1)[0])
    except ValueError:   # the header: no row yet
        return None


#: Bytes read at a time when a run log is streamed.
LOG_CHUNK_BYTES = 64 * 1024


def complete_rows_size(fh) -> int:
    """Bytes of an open log up to its last complete row (its last newline), 0 without one.
    Reads backwards from the end one chunk at a time: at most the last (partial) row is read."""
    fh.seek(0, os.SEEK_END)
    end = fh.tell()
    while end > 0:
        start = max(0, end - LOG_CHUNK_BYTES)
        fh.seek(start)
        chunk = fh.read(end - start)
        k = chunk.rfind(b"\n")
        if k >= 0:
            return start + k + 1
        end = start
    return 0


def open_complete_rows(path: Path, header: str) -> tuple[Iterable[bytes], int]:
    """A run log to send: (an iterator over its bytes up to its last complete row as of now, in
    chunks of at most LOG_CHUNK_BYTES, and their total size). The header alone when the file
    does not exist or has no complete line. Rows appended meanwhile are not sent (the size
    announced stays true); memory is one chunk whatever the log's size."""
    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        data = (header + "\n").encode()
        return iter((data,)), len(data)
    except OSError as exc:
        raise storage_error(f"read the run log {path.name}", exc) from None
    try:
        size = complete_rows_size(fh)
    except OSError as exc:
        fh.close()
        raise storage_error(f"read the run log {path.name}", exc) from None
    if size == 0:
        fh.close()
        data = (header + "\n").encode()
        return iter((data,)), len(data)

    def chunks():
        try:
            fh.seek(0)
            left = size
            while left > 0:
                data = fh.read(min(LOG_CHUNK_BYTES, left))
                if not data:  # cut shorter meanwhile (never by the console): end here
                    return
                left -= len(data)
                yield data
        finally:
            fh.close()

    return chunks(), size


def read_complete_rows(path: Path, header: str) -> bytes:
    """A log's bytes up to its last complete row; the header alone when nothing was written
    (the whole of `open_complete_rows` in memory: for small logs and tests)."""
    chunks, _ = open_complete_rows(path, header)
    return b"".join(chunks)
