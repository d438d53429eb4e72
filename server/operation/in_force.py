"""The payload and the on-line thresholds in force, kept across restarts of the console.

Every accepted ``PUT /api/payload`` and ``PUT /api/safety/threshold`` is stored (SQLite, table
``in_force`` of server/persistence/) once the loop holds it; a change that cannot be stored (a full
or read-only data directory) is undone and refused (507/503), so what is stored is what is in
force. At the next start `restore` validates each stored value again, against the limits of the
configuration loaded now (which may have changed meanwhile) and, for the payload, the load
margins at the pose the platform is at. A stored value that is not valid any more is refused:
one log line, one journal event (kind ``refused``, source ``cli``, with the stored value and the
reason), the stored row is dropped and the default stays in force (the bare platform; the
thresholds of ``[safety]``).
"""
from __future__ import annotations

import logging
import time
from typing import Any

from pydantic import ValidationError

from control_core.errors import ControlCoreError
from control_core.runtime.loop import StateError
from control_core.model.statics import Payload

from .limits import Refusal, check_payload, check_thresholds
from ..api.models.config import PayloadDocument
from ..api.models.runs import ThresholdsUpdate
from ..persistence import StorageError

log = logging.getLogger(__name__)

PAYLOAD = "payload"
THRESHOLDS = "thresholds"
#: How long `restore` waits for the loop's first cycle (the pose the payload is checked at), s.
FIRST_CYCLE_WAIT_S = 5.0


def set_payload(runtime, payload: Payload) -> None:
    """Put `payload` in force (runtime.set_payload: StateError, Refusal) and store it. When it
    cannot be stored the previous payload is put back and the StorageError raised."""
    previous = runtime.loop.payload
    runtime.set_payload(payload)
    try:
        runtime.store.save_in_force(PAYLOAD, payload.to_document())
    except StorageError:
        runtime.set_payload(previous)
        raise


def set_thresholds(runtime, cond_halt: float | None, cond_rate_warn: float | None) -> dict:
    """Put the thresholds in force and store them; returns the thresholds in force. When they
    cannot be stored the previous ones are put back and the StorageError raised."""
    loop = runtime.loop
    previous = loop.thresholds()
    loop.set_thresholds(cond_halt=cond_halt, cond_rate_warn=cond_rate_warn)
    now = loop.thresholds()
    try:
        runtime.store.save_in_force(THRESHOLDS, {"cond_halt": now["cond_halt"], "cond_rate_warn": now["cond_rate_warn"]})
    except StorageError:
        loop.set_thresholds(cond_halt=previous["cond_halt"], cond_rate_warn=previous["cond_rate_warn"])
        raise
    return now


def _errors_text(exc: BaseException) -> str:
    if isinstance(exc, ValidationError):
        parts = []
        for err in exc.errors()[:3]:
            loc = ".".join(str(p) for p in err.get("loc", ()))
            parts.append(f"{loc}: {err.get('msg')}" if loc else str(err.get("msg")))
        return "; ".join(parts)
    return str(exc)


def _refuse(runtime, key: str, value: Any, reason: str, default: str) -> None:
    message = f"stored {key} not restored ({reason}): {default} is in force"
    log.warning("%s", message)
    runtime.journal.record("refused", "cli", message, {"stored": value, "reason": reason})
    try:
        runtime.store.forget_in_force(key)
    except StorageError as exc:
        log.warning("stored %s: cannot drop it: %s", key, exc)


def _wait_first_cycle(runtime, timeout: float) -> None:
    """Until the loop has run a cycle (its pose estimate is then the platform's), at most `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        snap = runtime.loop.snapshot()
        if snap.get("cycle", 0):
            return
        time.sleep(0.02)


def _load(runtime, key: str, default: str) -> Any:
    """The stored value of `key`, or None (nothing stored, or unreadable: refused)."""
    try:
        stored = runtime.store.load_in_force(key)
    except StorageError as exc:
        log.warning("stored %s not restored (%s): %s is in force", key, exc, default)
        return None
    except ValueError as exc:
        _refuse(runtime, key, None, f"not JSON: {exc}", default)
        return None
    return None if stored is None else stored[0]


def restore(runtime) -> dict:
    """Put the stored payload and thresholds back in force, each validated again (see the module
    docstring). Returns what was restored: {"payload": document | None, "thresholds": dict | None}."""
    out: dict = {PAYLOAD: None, THRESHOLDS: None}
    cfg = runtime.cfg
    default = "the configured thresholds"
    value = _load(runtime, THRESHOLDS, default)
    if value is not None:
        try:
            if not isinstance(value, dict) or set(value) != {"cond_halt", "cond_rate_warn"}:
                raise ValueError('not {"cond_halt": number, "cond_rate_warn": number}')
            update = ThresholdsUpdate.model_validate(value)
            check_thresholds(cfg, update.cond_halt, update.cond_rate_warn)
            runtime.loop.set_thresholds(cond_halt=update.cond_halt, cond_rate_warn=update.cond_rate_warn)
        except (ValidationError, ValueError, Refusal, StateError) as exc:
            _refuse(runtime, THRESHOLDS, value, _errors_text(exc) if not isinstance(exc, Refusal) else exc.message,
                    default)
        else:
            out[THRESHOLDS] = runtime.loop.thresholds()
    default = "the bare platform"
    value = _load(runtime, PAYLOAD, default)
    if value is not None:
        try:
            masses = PayloadDocument.model_validate(value).model_dump()["masses"]
            check_payload(cfg, masses)
            payload = Payload.from_document({"masses": masses})
            _wait_first_cycle(runtime, FIRST_CYCLE_WAIT_S)
            runtime.set_payload(payload)  # the load margins at the current pose, then loop and plant
        except (ValidationError, Refusal, ControlCoreError, StateError) as exc:
            _refuse(runtime, PAYLOAD, value, exc.message if isinstance(exc, Refusal) else _errors_text(exc), default)
        else:
            out[PAYLOAD] = payload.to_document()
    restored = [f"payload {Payload.from_document(out[PAYLOAD]).weight:g} kgf ({len(out[PAYLOAD]['masses'])} "
                f"mass(es))" if out[PAYLOAD] is not None else None,
                (f"thresholds cond_halt {out[THRESHOLDS]['cond_halt']:g}, cond_rate_warn "
                 f"{out[THRESHOLDS]['cond_rate_warn']:g}/s") if out[THRESHOLDS] is not None else None]
    restored = [r for r in restored if r]
    if restored:
        message = f"restored from the store: {'; '.join(restored)}"
        log.info("%s", message)
        runtime.journal.record("state", "cli", message, {k: v for k, v in out.items() if v is not None})
    return out
