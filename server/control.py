"""Control authority (API.md, Security model): one user *in control* at a time.

Only the holder may start motion (runs, park, engage, move, stream start/stop, streamed
targets) or change gains, thresholds and the payload; anyone may halt; a halt is reset by the
holder or by an engineer. With nobody in control, the first such command of an operator (or an
engineer) takes control for them, journaled: a single user and every existing script work
unchanged. Control is released explicitly, or after ``idle_s`` seconds without a command from
the holder while the platform is at rest (idle, done, parked, halted).

Taking control while another user holds it is refused (409, naming the holder) unless an
engineer says ``force``, which is journaled with the previous holder."""
from __future__ import annotations

import threading
import time
from collections.abc import Callable

from control_core.states import RESTING_STATES

from .users import User


class ControlRefused(Exception):
    """409: another user is in control, or this user holds no control to release."""

    def __init__(self, message: str, holder: str | None):
        super().__init__(message)
        self.message = message
        self.holder = holder


class ControlAuthority:
    """Who is in control, since when; thread-safe (handlers run on the event loop and in threads).

    journal : ``record(kind, source, message, data)`` (server/journal.py).
    state : the console's state now (for the idle release: only at rest).
    idle_s : seconds without a command from the holder, at rest, after which control is released.
    """

    def __init__(self, journal, state: Callable[[], str], idle_s: float, clock: Callable[[], float] = time.time):
        self.journal = journal
        self.state = state
        self.idle_s = idle_s
        self.clock = clock
        self._lock = threading.Lock()
        self._holder: str | None = None
        self._since: float | None = None
        self._last: float | None = None   # the holder's last command (clock)
        self._rest_since: float | None = None
        self.version = 0

    # --- reading -------------------------------------------------------------------------------

    def status(self) -> dict:
        self.expire()
        with self._lock:
            return {"holder": self._holder, "since": self._since, "last_command": self._last,
                    "idle_release_s": self.idle_s}

    @property
    def holder(self) -> str | None:
        return self._holder

    def expire(self) -> None:
        """Release control after ``idle_s`` without a command from the holder, at rest."""
        if self._holder is None:
            return
        try:
            at_rest = self.state() in RESTING_STATES
        except Exception:  # the loop is being restarted: no release on that account
            at_rest = False
        now = self.clock()
        with self._lock:
            if self._holder is None:
                return
            if not at_rest:
                self._rest_since = None
                return
            if self._rest_since is None:
                self._rest_since = now
            idle_from = max(self._last or now, self._rest_since)
            if now - idle_from < self.idle_s:
                return
            name, since = self._holder, self._since
            self._set(None)
        self.journal.record("command", "rest", f"control released: {name} sent no command for {self.idle_s:g} s",
                            {"control": "idle release", "user": name, "held_since": since, "idle_s": self.idle_s})

    # --- changing ------------------------------------------------------------------------------

    def _set(self, name: str | None) -> None:
        now = self.clock()
        self._holder = name
        self._since = now if name is not None else None
        self._last = now if name is not None else None
        self._rest_since = None
        self.version += 1

    def take(self, user: User, force: bool = False) -> dict:
        """Take control. 409 while another holds it, unless ``force`` by an engineer."""
        self.expire()
        with self._lock:
            previous = self._holder
            if previous == user.name:
                self._last = self.clock()
                return self._status_locked()
            if previous is not None and not (force and user.may("engineer")):
                why = ("" if not force else f" (force needs the engineer role; {user.name} is {user.role})")
                raise ControlRefused(f"{previous} is in control since {_clock(self._since)}: they release it, or "
                                     f"an engineer takes it with force{why}", previous)
            self._set(user.name)
            answer = self._status_locked()
        if previous is None:
            self.journal.record("command", "rest", f"control taken by {user.name}", {"control": "take",
                                "user": user.name, "role": user.role})
        else:
            self.journal.record("command", "rest", f"control taken by {user.name} from {previous} by force",
                                {"control": "force", "user": user.name, "role": user.role, "previous": previous})
        return answer

    def release(self, user: User) -> dict:
        """Release control: only its holder may (409 otherwise)."""
        self.expire()
        with self._lock:
            if self._holder != user.name:
                holder = self._holder
                raise ControlRefused(f"{user.name} is not in control (" + (f"{holder} is)" if holder else
                                     "nobody is)") + ": nothing to release", holder)
            self._set(None)
            answer = self._status_locked()
        self.journal.record("command", "rest", f"control released by {user.name}",
                            {"control": "release", "user": user.name})
        return answer

    def require(self, user: User, what: str, engineer_overrides: bool = False) -> None:
        """The user may do ``what`` (motion, gains, thresholds, payload): they hold control, or
        nobody does and they take it now (journaled); ``engineer_overrides``: an engineer may
        anyway (the reset of a halt). 409 naming the holder otherwise."""
        self.expire()
        taken = False
        with self._lock:
            holder = self._holder
            if holder == user.name:
                self._last = self.clock()
                return
            if holder is not None:
                if engineer_overrides and user.may("engineer"):
                    return
                raise ControlRefused(f"{what}: {holder} is in control since {_clock(self._since)}; only the "
                                     f"holder may (take control first: POST /api/control/take)", holder)
            self._set(user.name)
            taken = True
        if taken:
            self.journal.record("command", "rest", f"control taken by {user.name} with their first command ({what})",
                                {"control": "take on first command", "user": user.name, "role": user.role,
                                 "command": what})

    def holds(self, name: str) -> bool:
        """Whether ``name`` is in control now (a streamed target: no take on the way)."""
        if self._holder == name:
            with self._lock:
                if self._holder == name:
                    self._last = self.clock()
                    return True
        return False

    def _status_locked(self) -> dict:
        return {"holder": self._holder, "since": self._since, "last_command": self._last,
                "idle_release_s": self.idle_s}


def _clock(t: float | None) -> str:
    return time.strftime("%H:%M:%S", time.localtime(t)) if t else "?"
