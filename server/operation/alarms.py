"""Alarms held by the server (API.md, Alarms), in the manner of ISA-18.2: one alarm per cause,
shared by every browser and script, journaled.

An alarm has a cause (its key: a halt reason with its numbers left out is one cause), a priority
(`PRIORITIES`), a text, and the times it was raised, cleared (its condition went away) and
acknowledged, with who acknowledged it. It stands (its id is in every telemetry frame's
``alarms``) until it is both cleared and acknowledged; shelving hides a standing alarm for a
limited time (``shelved_until``), after which it stands again. A cause that comes back while its
alarm still stands returns to that alarm (``count`` goes up; acknowledged again if it had been);
once the alarm is cleared and acknowledged the cause raises a new one.

`AlarmBoard.observe` turns what the server sees of the loop into alarms: each halt is an alarm
(``high`` when the loop decided it, a fault; ``medium`` for an operator's or the console's own
halt), cleared when the halt is reset. A stream has three (the frame's ``motion.stream``):
``stream:held`` (``medium``: no usable target for ``motion.stream_timeout_ms``, the platform
stopped and holds; cleared when targets are followed again or the stream ends),
``stream:lost`` (``high``: none for ``motion.stream_park_s``, the platform parks on its own;
cleared when that park ends) and ``stream:dropped`` (``medium``: targets dropped before the loop,
from a sender the stream does not follow (a restarted sender) or not targets at all, raised once
while they keep coming; cleared when the stream ends or follows another source). Other parts of the console raise and clear their own with
`AlarmBoard.raise_alarm` and `AlarmBoard.clear`.
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from control_core.runtime.states import RUN_STATES

from ..persistence.journal import warning_key

PRIORITIES = ("low", "medium", "high", "critical")
#: Alarms kept: the standing ones and the most recent others, at most this many.
KEEP = 200


class AlarmError(Exception):
    """404 (no such alarm) or 409 (the alarm cannot be shelved now), with the field and value."""

    def __init__(self, status: int, message: str, field: str, value=None, limit=None):
        super().__init__(message)
        self.status = status
        self.message = message
        self.field = field
        self.value = value
        self.limit = limit


class AlarmBoard:
    """The console's alarms; thread-safe. ``version`` goes up at every change (frames carry it)."""

    def __init__(self, journal, max_shelve_minutes: float = 480.0, clock: Callable[[], float] = time.time,
                 stream_timeout_ms: float | None = None, stream_park_s: float | None = None):
        self.journal = journal
        #: The stream's hold and park times (``motion`` of the configuration), named in the texts.
        self.stream_timeout_ms, self.stream_park_s = stream_timeout_ms, stream_park_s
        self.max_shelve_minutes = max_shelve_minutes
        self.clock = clock
        self._lock = threading.Lock()
        self._alarms: OrderedDict[str, dict] = OrderedDict()   # id → alarm, oldest first
        self._by_cause: dict[str, str] = {}                     # cause → id of its standing alarm
        self._seq = 0
        self.version = 0
        self._state: str | None = None
        self._reason: str | None = None
        self._run_t: float | None = None
        self._stream: dict | None = None      # the last frame's motion.stream while streaming
        self._lost_park = False               # parking after a lost stream

    # --- reading -------------------------------------------------------------------------------

    @staticmethod
    def _standing(a: dict) -> bool:
        return a["cleared"] is None or a["acknowledged"] is None

    def list(self) -> list[dict]:
        """Every alarm kept, the standing ones first, newest first within each."""
        with self._lock:
            items = [dict(a) for a in reversed(self._alarms.values())]
        return sorted(items, key=lambda a: not self._standing(a))

    def active_ids(self) -> list[str]:
        """The standing alarms that are not shelved now, newest first."""
        now = self.clock()
        with self._lock:
            return [a["id"] for a in reversed(self._alarms.values())
                    if self._standing(a) and not (a["shelved_until"] and a["shelved_until"] > now)]

    def get(self, alarm_id: str) -> dict:
        with self._lock:
            alarm = self._alarms.get(alarm_id)
            if alarm is None:
                shown = alarm_id if len(alarm_id) <= 80 else alarm_id[:80] + "…"
                raise AlarmError(404, f"no alarm {shown!r}", "id", shown)
            return dict(alarm)

    # --- raising and clearing ------------------------------------------------------------------

    def raise_alarm(self, cause: str, priority: str, text: str, **details) -> dict:
        """Raise the alarm of ``cause`` (or return to its standing one); journaled."""
        if priority not in PRIORITIES:
            raise ValueError(f"alarm priority must be one of {PRIORITIES}, got {priority!r}")
        now = self.clock()
        with self._lock:
            alarm = self._alarms.get(self._by_cause.get(cause, ""))
            if alarm is not None and self._standing(alarm):
                alarm.update(cleared=None, text=text, priority=priority, last_raised=now,
                             count=alarm["count"] + 1, **details)
                if alarm["acknowledged"] is not None:
                    alarm.update(acknowledged=None, acknowledged_by=None)
                again = True
            else:
                self._seq += 1
                alarm = {"id": f"A{self._seq}", "cause": cause, "priority": priority, "text": text, "raised": now,
                         "last_raised": now, "count": 1, "cleared": None, "acknowledged": None,
                         "acknowledged_by": None, "shelved_until": None, "shelved_by": None, **details}
                self._alarms[alarm["id"]] = alarm
                self._by_cause[cause] = alarm["id"]
                self._prune()
                again = False
            self.version += 1
            out = dict(alarm)
        self.journal.record("alarm", "loop", f"alarm {out['id']} ({priority}) {'raised again' if again else 'raised'}: "
                            f"{text}", {"alarm": out["id"], "cause": cause, "priority": priority, "count": out["count"]})
        return out

    def clear(self, cause_prefix: str, note: str) -> list[str]:
        """Clear the standing alarms whose cause starts with ``cause_prefix`` (their condition went
        away); they stand until acknowledged. Returns their ids."""
        now = self.clock()
        cleared = []
        with self._lock:
            for alarm in self._alarms.values():
                if alarm["cleared"] is None and alarm["cause"].startswith(cause_prefix):
                    alarm["cleared"] = now
                    alarm["cleared_note"] = note
                    cleared.append(alarm["id"])
            if cleared:
                self.version += 1
        for alarm_id in cleared:
            self.journal.record("alarm", "loop", f"alarm {alarm_id} cleared: {note}", {"alarm": alarm_id, "note": note})
        return cleared

    def _prune(self) -> None:
        while len(self._alarms) > KEEP:
            old = next((k for k, a in self._alarms.items() if not self._standing(a)), None)
            if old is None:
                old = next(iter(self._alarms))
            alarm = self._alarms.pop(old)
            if self._by_cause.get(alarm["cause"]) == old:
                del self._by_cause[alarm["cause"]]

    # --- the operators -------------------------------------------------------------------------

    def acknowledge(self, alarm_id: str, user: str) -> dict:
        """Acknowledge (journaled with who); acknowledging again changes nothing."""
        with self._lock:
            alarm = self._alarms.get(alarm_id)
            if alarm is None:
                pass
            elif alarm["acknowledged"] is None:
                alarm["acknowledged"] = self.clock()
                alarm["acknowledged_by"] = user
                self.version += 1
                out = dict(alarm)
                fresh = True
            else:
                out, fresh = dict(alarm), False
        if alarm is None:
            self.get(alarm_id)   # raises the 404
        if fresh:
            self.journal.record("alarm", "rest", f"alarm {alarm_id} acknowledged by {user}: {out['text']}",
                                {"alarm": alarm_id, "user": user, "cause": out["cause"]})
        return out

    def shelve(self, alarm_id: str, minutes: float, user: str) -> dict:
        """Hide a standing alarm for ``minutes`` (within (0, max_shelve_minutes]); journaled."""
        if not isinstance(minutes, (int, float)) or isinstance(minutes, bool) or not 0 < minutes <= self.max_shelve_minutes:
            raise AlarmError(422, f"minutes: {minutes!r} is outside (0, {self.max_shelve_minutes:g}] min",
                             "minutes", minutes, self.max_shelve_minutes)
        current = self.get(alarm_id)
        if not self._standing(current):
            raise AlarmError(409, f"alarm {alarm_id} is cleared and acknowledged: there is nothing to shelve",
                             "id", alarm_id)
        until = self.clock() + minutes * 60.0
        with self._lock:
            alarm = self._alarms[alarm_id]
            alarm["shelved_until"] = until
            alarm["shelved_by"] = user
            self.version += 1
            out = dict(alarm)
        self.journal.record("alarm", "rest", f"alarm {alarm_id} shelved by {user} for {minutes:g} min: {out['text']}",
                            {"alarm": alarm_id, "user": user, "minutes": minutes, "until": until})
        return out

    # --- kept across a restart (server/persistence/kept_state.py) ------------------------------------------------

    def standing(self) -> list[dict]:
        """The standing alarms (not yet both cleared and acknowledged), oldest first."""
        with self._lock:
            return [dict(a) for a in self._alarms.values() if self._standing(a)]

    @property
    def seq(self) -> int:
        """The number of the last alarm raised (ids are A1, A2, ...)."""
        return self._seq

    def restore(self, kept: list[dict], seq: int = 0) -> int:
        """Take back the standing alarms a previous console process held (``standing``'s dicts),
        as they were (raised, acknowledged and by whom, shelved), and its alarm numbering
        (``seq``: new ids go on after it); a halt alarm not yet cleared is cleared when the loop is
        seen not halted. Malformed entries are skipped. Returns how many."""
        restored = 0
        with self._lock:
            self._seq = max(self._seq, seq)
            for alarm in kept:
                if not _restorable(alarm) or alarm["id"] in self._alarms:
                    continue
                self._alarms[alarm["id"]] = dict(alarm)
                self._by_cause[alarm["cause"]] = alarm["id"]
                self._seq = max(self._seq, int(alarm["id"][1:]))
                if alarm["cause"].startswith("halt:") and alarm["cleared"] is None:
                    self._state, self._reason = "halted", alarm.get("reason")
                restored += 1
            if restored:
                self._prune()
                self.version += 1
        if restored:
            self.journal.record("alarm", "cli", f"{restored} standing alarm(s) restored after the console restarted",
                                {"restored": restored})
        return restored

    # --- what the server sees of the loop ----------------------------------------------------------

    def observe(self, snap: dict, operator_sources: dict[str, str]) -> None:
        """One look at the loop's snapshot: a new halt raises its alarm, a reset clears it."""
        state = snap.get("state")
        reason = snap.get("halt_reason")
        before = self._state
        if state in RUN_STATES and isinstance(snap.get("t"), (int, float)):
            self._run_t = snap["t"]   # a halt's frame no longer carries the trajectory time
        if state == "halted" and (before != "halted" or reason != self._reason):
            reason_text = reason or "no reason given"
            source = operator_sources.get(reason or "")
            fault = source is None
            self.raise_alarm(f"halt:{warning_key(reason_text)}", "high" if fault else "medium",
                             ("halted by the loop: " if fault else "halted: ") + reason_text,
                             reason=reason, t=self._run_t if before in RUN_STATES else None,
                             run_id=snap.get("run_id"), during=before,
                             kind="fault" if fault else "halt")
        elif before == "halted" and state not in ("halted", None):
            self.clear("halt:", f"halt reset ({state})")
        self._observe_stream(snap, before, state)
        self._state, self._reason = state, reason

    def _present(self, cause: str) -> bool:
        """Whether the alarm of ``cause`` stands with its condition still present (not cleared)."""
        with self._lock:
            alarm = self._alarms.get(self._by_cause.get(cause, ""))
            return alarm is not None and alarm["cleared"] is None

    def _observe_stream(self, snap: dict, before: str | None, state: str | None) -> None:
        """The stream's alarms: held without a target, lost (the park on its own), targets dropped."""
        motion = snap.get("motion")
        stream = motion.get("stream") if isinstance(motion, dict) and state == "streaming" else None
        last = self._stream
        if isinstance(stream, dict):
            if stream.get("held") and not (last or {}).get("held"):
                after = f" for {self.stream_timeout_ms:g} ms" if self.stream_timeout_ms else ""
                park = f"; it parks after {self.stream_park_s:g} s without one" if self.stream_park_s else ""
                self.raise_alarm("stream:held", "medium", f"stream: no usable target{after} from "
                                 f"{stream.get('source') or 'any sender'}: the platform stopped and holds{park}",
                                 kind="stream", source=stream.get("source"), during=state)
            elif last and last.get("held") and not stream.get("held"):
                self.clear("stream:held", "targets followed again")
            if last is not None and stream.get("source") != last.get("source"):
                self.clear("stream:dropped", f"the stream follows {stream.get('source') or 'the next sender'}")
            dropped, before_dropped = (_count(x.get("dropped")) for x in (stream, last or {}))
            if dropped > before_dropped and (last is None or stream.get("source") == last.get("source")) \
                    and not self._present("stream:dropped"):
                self.raise_alarm("stream:dropped", "medium", f"stream: {dropped} target(s) dropped, not followed: "
                                 f"from a sender the stream does not follow (it follows "
                                 f"{stream.get('source') or 'the first sender'}) or not a target",
                                 kind="stream", source=stream.get("source"), dropped=dropped, during=state)
            self._stream = dict(stream)
            return
        if last is None:
            if self._lost_park and state != "parking":
                self._lost_park = False
                self.clear("stream:lost", f"the park after the lost stream ended ({state})")
            return
        self._stream = None
        self.clear("stream:held", f"the stream ended ({state})")
        self.clear("stream:dropped", f"the stream ended ({state})")
        if before == "streaming" and state == "parking":
            after = f" for {self.stream_park_s:g} s" if self.stream_park_s else ""
            self.raise_alarm("stream:lost", "high", f"stream lost: no usable target{after} from "
                             f"{last.get('source') or 'any sender'}: the platform parks on its own",
                             kind="stream", source=last.get("source"), during=before)
            self._lost_park = True


def _count(value) -> int:
    """A count from a frame (0 for anything but a non-negative int)."""
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 0 else 0


_TIMES = ("raised", "last_raised", "cleared", "acknowledged", "shelved_until")


def _restorable(alarm) -> bool:
    """A kept alarm this board can hold: its id A<n>, a cause, a priority, a text, its times."""
    if not isinstance(alarm, dict):
        return False
    ident = alarm.get("id")
    if not (isinstance(ident, str) and ident[:1] == "A" and ident[1:].isdigit() and len(ident) < 20):
        return False
    if not (isinstance(alarm.get("cause"), str) and isinstance(alarm.get("text"), str)
            and alarm.get("priority") in PRIORITIES and isinstance(alarm.get("count"), int)):
        return False
    if not isinstance(alarm.get("raised"), (int, float)):
        return False
    return all(alarm.get(k) is None or isinstance(alarm.get(k), (int, float)) for k in _TIMES) and \
        all(alarm.get(k) is None or isinstance(alarm.get(k), str) for k in ("acknowledged_by", "shelved_by"))
