"""The calibration in force on a console (docs/API.md "Calibrations", docs/SPEC.md section 12b).

The records are the store's (server/persistence/calibrations.py, ``<data>/calibrations/``); a
record whose status is ``done`` holds its calibration document. Activating one puts its link
model in force everywhere at once: the loop (the computed-force gain, its τ, the feedforward;
loop command ``set_calibration``) and the off-line checks (load margins with friction, the
valves' speeds, the feedforward's demand). Deactivating returns both to Table 1. Which one is in
force is kept (table ``in_force``, key ``calibration``) and put back at the next start, checked
again; ``serve --calibration FILE`` imports a document file and activates it at start.

Activation and deactivation are refused while a run or a motion is under way (holding excepted:
the states a run may start from, and halted); a document that is not valid is refused with the
field that is wrong, and nothing changes.
"""
from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

from control_core.calibration.document import CalibrationDocument, DocumentError
from control_core.calibration.use import read_document
from control_core.runtime.loop import START_STATES, StateError

from .limits import Refusal, item
from ..persistence import StorageError
from ..persistence.calibrations import ID_PATTERN, CalibrationStore

log = logging.getLogger(__name__)

__all__ = ["Calibrations", "IN_FORCE_KEY", "CHANGE_STATES", "record_of"]

#: The ``in_force`` key of the calibration in force.
IN_FORCE_KEY = "calibration"
#: The states in which the calibration in force may change.
CHANGE_STATES = START_STATES + ("halted",)
#: The fields of a record that GET /api/calibrations/{id} answers (the document has its own route).
SUMMARY_FIELDS = ("id", "status", "reason", "run_ids", "parameters", "fit", "created", "config_hash", "payload")
#: The fields GET /api/calibrations/{id} adds for a calibration made on this console (not in the list).
DETAIL_FIELDS = ("excitation", "series", "seconds", "spreads")


def record_of(doc: CalibrationDocument) -> dict[str, Any]:
    """The stored record of a finished calibration: status done, its parameters and fit, and the
    document itself."""
    text = doc.to_json()
    return {"id": doc.id, "status": "done", "reason": None, "run_ids": list(text.get("run_ids") or []),
            "parameters": text["parameters"], "fit": text.get("fit"), "created": text.get("created"),
            "config_hash": text.get("config_hash"), "payload": text.get("payload"), "document": text}


def _document_refusal(exc: DocumentError) -> Refusal:
    message = f"not a valid calibration document: {exc}"
    field = str(exc).split(":", 1)[0] if ":" in str(exc) else None
    return Refusal(422, message, [item(message, field)])


class Calibrations:
    """The console's calibrations and the one in force. ``runtime``: its loop, checks, store and
    journal."""

    def __init__(self, runtime) -> None:
        self.runtime = runtime
        self.store = CalibrationStore(Path(runtime.store.data_dir) / "calibrations")
        self._lock = threading.Lock()
        self.active_id: str | None = None

    # --- reads ------------------------------------------------------------------------------

    def list(self) -> list[dict[str, Any]]:
        """Every record's summary, newest first, each with ``active``."""
        return [self._summary(r) for r in self.store.list()]

    def get(self, cal_id: str) -> dict[str, Any]:
        """A record's summary with, for one made on this console, its excitation's summary, the
        validation series and the identification's seconds; Refusal 404 when there is none."""
        record = self._record(cal_id)
        return {**self._summary(record), **{k: record[k] for k in DETAIL_FIELDS if record.get(k) is not None}}

    def document(self, cal_id: str) -> dict[str, Any]:
        """The calibration document of a finished calibration; 404 unknown, 409 not finished."""
        record = self._record(cal_id)
        doc = record.get("document")
        if record.get("status") != "done" or not isinstance(doc, dict):
            raise Refusal(409, f"calibration {cal_id!r} is {record.get('status')}: it has no document "
                               f"({record.get('reason') or 'not finished'})", [item("no document", "id", cal_id)])
        return doc

    def _record(self, cal_id: str) -> dict[str, Any]:
        try:
            return self.store.get(cal_id)
        except KeyError:
            raise Refusal(404, f"no calibration {cal_id!r}", [item(f"no calibration {cal_id!r}", "id", cal_id)]) from None

    def _summary(self, record: dict[str, Any]) -> dict[str, Any]:
        out = {k: record.get(k) for k in SUMMARY_FIELDS}
        out["run_ids"] = out["run_ids"] or []
        out["active"] = record.get("id") == self.active_id
        return out

    # --- import -----------------------------------------------------------------------------

    def import_document(self, obj: Any) -> dict[str, Any]:
        """Store a calibration document (JSON) as a finished calibration; its summary. Refusal 422
        for an invalid document (the field named), 409 when another calibration has its id."""
        try:
            doc = CalibrationDocument.from_json(obj, self.runtime.cfg.actuator)
        except DocumentError as exc:
            raise _document_refusal(exc) from None
        record = record_of(doc)
        with self._lock:
            try:
                existing = self.store.get(doc.id)
            except KeyError:
                existing = None
            if existing is not None and existing.get("document") != record["document"]:
                raise Refusal(409, f"a different calibration {doc.id!r} is stored already",
                              [item("id in use", "id", doc.id)])
            if existing is None:
                self.store.put(record)
        self.runtime.journal.record("state", "cli", f"calibration {doc.id} imported", {"id": doc.id})
        return self._summary(record)

    def import_file(self, path: str | Path) -> str:
        """Import the document file `path` (CalibrationFileError naming the file and field); its id."""
        doc = read_document(path, self.runtime.cfg.actuator)
        self.import_document(doc.to_json())
        return doc.id

    # --- the calibration in force ----------------------------------------------------------

    def activate(self, cal_id: str) -> dict[str, Any]:
        """Put calibration `cal_id` in force (loop and checks); its summary. 404 unknown, 409 not
        finished or the console in a state where it cannot change, 422 a document the
        configuration in force refuses."""
        doc_json = self.document(cal_id)
        try:
            model = CalibrationDocument.from_json(doc_json, self.runtime.cfg.actuator).model(self.runtime.cfg.actuator)
        except DocumentError as exc:
            raise _document_refusal(exc) from None
        with self._lock:
            self._require_state("activate a calibration")
            self.runtime.loop.set_calibration(model.values(), cal_id)
            self.runtime.checks.link_model = model
            self.active_id = cal_id
            self._keep(cal_id)
        self.runtime.journal.record("state", "cli", f"calibration {cal_id} in force", {"id": cal_id})
        return self.get(cal_id)

    def deactivate(self) -> None:
        """Back to the nominal Table 1 model (loop and checks); 409 in a state where it cannot change."""
        with self._lock:
            self._require_state("deactivate the calibration")
            previous = self.active_id
            self.runtime.loop.set_calibration(None, None)
            self.runtime.checks.link_model = None
            self.active_id = None
            self._keep(None)
        if previous is not None:
            self.runtime.journal.record("state", "cli", f"calibration {previous} no longer in force; nominal",
                                        {"id": previous})

    def _require_state(self, what: str) -> None:
        state = self.runtime.loop.state
        if state not in CHANGE_STATES:
            raise StateError(f"cannot {what} while the console is {state}; it changes in {', '.join(CHANGE_STATES)}")

    def _keep(self, cal_id: str | None) -> None:
        store = self.runtime.store
        try:
            if cal_id is None:
                store.forget_in_force(IN_FORCE_KEY)
            else:
                store.save_in_force(IN_FORCE_KEY, {"id": cal_id})
        except StorageError as exc:
            log.warning("the calibration in force is not kept for the next start: %s", exc)

    def restore(self, path: str | Path | None = None, wait_s: float = 5.0) -> str | None:
        """At start: the document file `path` (``serve --calibration``) imported and put in force,
        else the calibration kept from the last start, checked again; the id in force or None. A
        kept calibration that cannot be put in force any more is dropped, with a log line and a
        journal event; a bad file raises (the console does not start on a wrong calibration)."""
        if path is not None:
            cal_id = self.import_file(path)
            self._wait_for_state(wait_s)
            self.activate(cal_id)
            return cal_id
        try:
            stored = self.runtime.store.load_in_force(IN_FORCE_KEY)
        except (StorageError, ValueError) as exc:
            log.warning("the kept calibration is not restored: %s", exc)
            return None
        value = None if stored is None else stored[0]
        cal_id = value.get("id") if isinstance(value, dict) else None
        if value is None:
            return None
        try:
            if not (isinstance(cal_id, str) and ID_PATTERN.match(cal_id)):
                raise Refusal(422, f"the kept value {value!r} is not a calibration id")
            self._wait_for_state(wait_s)
            self.activate(cal_id)
        except (Refusal, StateError) as exc:
            reason = exc.message if isinstance(exc, Refusal) else str(exc)
            message = f"kept calibration not restored ({reason}): the nominal model is in force"
            log.warning("%s", message)
            self.runtime.journal.record("refused", "cli", message, {"stored": value, "reason": reason})
            self._keep(None)
            return None
        return cal_id

    def _wait_for_state(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while self.runtime.loop.state not in CHANGE_STATES and time.monotonic() < deadline:
            time.sleep(0.02)
