"""Whether the platform was in motion under the console's control: a small file in the data
directory, present while the loop is in a motion mode (parking, moving, holding, streaming) and
removed when it leaves it or the console stops cleanly.

A console process that dies (SIGKILL, a power cut of the PC) during such a motion leaves the file
behind: the next console on the same data directory finds it and, on hardware, starts latched
halted ("previous motion interrupted"), as it does for an interrupted run (server/persistence/,
``Store.recover``).
"""
from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

from control_core.runtime.states import State

log = logging.getLogger(__name__)

FILE_NAME = "motion-active"
#: The loop's states in which the console commands a motion (the platform off its rest).
MOTION_STATES = frozenset(s.value for s in (State.PARKING, State.MOVING, State.HOLDING, State.STREAMING))


class MotionMarker:
    def __init__(self, data_dir: Path):
        self.path = Path(data_dir) / FILE_NAME
        self._present = self.path.exists()
        self._state: str | None = None

    def read(self) -> dict | None:
        """What the marker says ({"state", "since"}), or None when there is none."""
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return None
        except OSError as exc:
            log.warning("cannot read %s: %s", self.path, exc)
            return {"state": "unknown", "since": None}
        try:
            value = json.loads(text)
            return value if isinstance(value, dict) and "state" in value else {"state": "unknown", "since": None}
        except ValueError:   # half-written when the process died: a motion all the same
            return {"state": "unknown", "since": None}

    def update(self, state: str | None) -> None:
        """Follow the loop's state: the file written on entering a motion state (and rewritten on
        changing to another one), removed on leaving them."""
        state = getattr(state, "value", state)
        if state in MOTION_STATES:
            if not self._present or state != self._state:   # the latest motion is named
                self._write(state)
        elif self._present:
            self.clear()

    def _write(self, state: str) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(json.dumps({"state": state, "since": time.time()}))
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
            self._present, self._state = True, state
        except OSError as exc:  # a full disk must not stop the console
            log.warning("cannot write %s: %s", self.path, exc)

    def clear(self) -> None:
        try:
            self.path.unlink(missing_ok=True)
            self._present, self._state = False, None
        except OSError as exc:
            log.warning("cannot remove %s: %s", self.path, exc)
