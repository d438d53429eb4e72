"""The console's calibrations: one JSON record per calibration in ``<data>/calibrations/``.

A record is what ``GET /api/calibrations/{id}`` answers (docs/API.md "Calibrations"): its id,
status (exciting, identifying, done, refused, failed), reason, run ids, parameters, fit, and for
a finished calibration the calibration document itself (control_core.calibration.document).
Records are written atomically, readable by their owner only; an unreadable record is listed as
failed with the reason, never dropped silently.
"""
from __future__ import annotations

import json
import logging
import re
import threading
from pathlib import Path
from typing import Any

from .files import storage_error, write_atomically

log = logging.getLogger(__name__)

__all__ = ["CalibrationStore", "ID_PATTERN", "STATUSES"]

ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,79}$")
STATUSES = ("exciting", "identifying", "done", "refused", "failed")


class CalibrationStore:
    """Calibration records under ``root`` (created on first write)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self._lock = threading.Lock()

    def _path(self, cal_id: str) -> Path:
        if not isinstance(cal_id, str) or not ID_PATTERN.match(cal_id):
            raise KeyError(cal_id)
        return self.root / f"{cal_id}.json"

    def put(self, record: dict[str, Any]) -> None:
        """Store (or replace) a record; StorageError (507/503) when the directory cannot be written."""
        status = record.get("status")
        if status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {status!r}")
        path = self._path(record.get("id"))
        text = json.dumps(record, sort_keys=True, allow_nan=False)
        with self._lock:
            try:
                write_atomically(path, text)
            except OSError as exc:
                raise storage_error(f"write the calibration {record['id']}", exc) from exc

    def get(self, cal_id: str) -> dict[str, Any]:
        """The record; KeyError when there is none (or the id is not a calibration id)."""
        path = self._path(cal_id)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise KeyError(cal_id) from None
        except OSError as exc:
            raise storage_error(f"read the calibration {cal_id}", exc) from exc
        try:
            record = json.loads(text)
            if not isinstance(record, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            log.error("calibration record %s is unreadable (%s)", path, exc)
            return {"id": cal_id, "status": "failed", "reason": f"the stored record is unreadable: {exc}"}
        return record

    def list(self) -> list[dict[str, Any]]:
        """Every record, newest first (by ``created``, then id)."""
        if not self.root.is_dir():
            return []
        records = [self.get(p.stem) for p in self.root.glob("*.json") if ID_PATTERN.match(p.stem)]
        return sorted(records, key=lambda r: (str(r.get("created") or ""), r["id"]), reverse=True)

