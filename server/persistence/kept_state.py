"""What the console keeps across a restart of its process besides the store: the standing alarms
(with their raised / acknowledged / shelved times and who acknowledged) and who is in control
(with since), in ``console_state.json`` of the data directory.

Written whole each time something changes: a temporary file of the same directory (mode 0600)
renamed over the old one, so a reader sees the old file or the new one, never half of one. A
file that cannot be read or parsed, or holds something else, is logged and ignored: the console
starts without what it would have held, never fails to start on its account."""
from __future__ import annotations

import json
import logging
from pathlib import Path

from .files import write_atomically

log = logging.getLogger(__name__)

FILE_NAME = "console_state.json"
#: The file's format; another value is ignored (logged).
FORMAT = 1


class KeptState:
    """The data directory's ``console_state.json``: ``load()`` what a previous process kept,
    ``save(alarms, control)`` what this one holds now."""

    def __init__(self, data_dir: str | Path):
        self.path = Path(data_dir) / FILE_NAME
        self._saved: str | None = None

    def load(self) -> dict:
        """``{"alarms": [dict, ...], "control": dict}``; empty lists/dicts when there is no file
        or it is unreadable or malformed (logged)."""
        empty = {"alarms": [], "control": {}, "alarm_seq": 0}
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return empty
        except (OSError, UnicodeDecodeError) as exc:
            log.error("kept console state %s cannot be read (%s): starting without it", self.path, exc)
            return empty
        try:
            data = json.loads(text)
        except ValueError as exc:
            log.error("kept console state %s is not JSON (%s): starting without it", self.path, exc)
            return empty
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            log.error("kept console state %s is not format %d: starting without it", self.path, FORMAT)
            return empty
        alarms = data.get("alarms")
        control = data.get("control")
        seq = data.get("alarm_seq")
        return {"alarms": [a for a in alarms if isinstance(a, dict)] if isinstance(alarms, list) else [],
                "control": control if isinstance(control, dict) else {},
                "alarm_seq": seq if isinstance(seq, int) and not isinstance(seq, bool) and 0 <= seq < 10**12 else 0}

    def save(self, alarms: list[dict], control: dict, alarm_seq: int = 0) -> bool:
        """Write what is held now (atomically, mode 0600); nothing when it did not change.
        ``alarm_seq``: the last alarm number given (new ids go on after it). Returns whether it
        was written; an error is logged (the console goes on)."""
        text = json.dumps({"format": FORMAT, "alarms": alarms, "control": control, "alarm_seq": alarm_seq},
                          sort_keys=True, allow_nan=False, default=str)
        if text == self._saved:
            return False
        try:
            write_atomically(self.path, text)
        except (OSError, ValueError) as exc:
            log.error("kept console state %s cannot be written (%s)", self.path, exc)
            return False
        self._saved = text
        return True



class Keeper:
    """Keeps a console's standing alarms and its holder of control in a `KeptState`: ``restore``
    once at start, then ``save`` whenever ``due`` (something changed)."""

    def __init__(self, kept: KeptState, alarms, control):
        self.kept = kept
        self.alarms = alarms
        self.control = control
        self._seen: tuple | None = None

    def restore(self, holder_may_hold) -> None:
        """What a previous process kept: its standing alarms, and its holder when
        ``holder_may_hold(name)`` (still an active operator or engineer; logged otherwise)."""
        data = self.kept.load()
        try:
            self.alarms.restore(data["alarms"], data["alarm_seq"])
        except Exception:  # never fail the start on what a previous process left
            log.exception("kept alarms in %s could not be restored", self.kept.path)
        holder = data["control"].get("holder")
        if isinstance(holder, str) and holder:
            if holder_may_hold(holder):
                self.control.restore(data["control"])
            else:
                log.warning("control not restored to %r: no longer an active operator or engineer", holder[:64])
        self._seen = None

    def due(self) -> bool:
        return (self.alarms.version, self.control.snapshot()) != self._seen

    def save(self) -> None:
        seen = (self.alarms.version, self.control.snapshot())
        self.kept.save(self.alarms.standing(), seen[1], self.alarms.seq)
        self._seen = seen
