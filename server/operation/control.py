"""Control authority (API.md, Security model): one user *in control* at a time.

Only the holder may start motion (runs, park, engage, move, stream start/stop, streamed
targets) or change gains, thresholds and the payload; anyone may halt; a halt is reset by the
holder or by an engineer. With nobody in control, the first such command of an operator (or an
engineer) takes control for them, journaled: a single user and every existing script work
unchanged. Control is released explicitly, or after ``idle_s`` seconds without a command from
the holder while the platform is at rest (idle, done, parked, halted).

Taking control while another user holds it is refused (409, naming the holder) unless an
engineer says ``force``, which is journaled with the previous holder. The holder (or an engineer)
may hand control over to a named operator or engineer (journaled with both names).

On live hardware (``arm_required``) a motion command (a run, park, engage, move, stream start)
also needs the holder to have armed the platform first: an arm is good for one motion command
(consumed by it; given back when the command is refused) and expires after ``arm_timeout_s``;
a halt, a reset, a release, a take or a hand-over disarms."""
from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator

from control_core.runtime.states import RESTING_STATES

from ..persistence.users import User


#: The answer to a motion command on live hardware that was not armed.
NOT_ARMED = "not armed: arm the platform first (POST /api/control/arm)"


class ControlRefused(Exception):
    """409: another user is in control, this user holds no control to release, or the platform
    is not armed; 404/422: a hand-over to a user who does not exist or may not hold control.
    ``field``/``value``: what was wrong (default: ``control``, the holder)."""

    def __init__(self, message: str, holder: str | None, *, status: int = 409, field: str = "control",
                 value=None):
        super().__init__(message)
        self.message = message
        self.holder = holder
        self.status = status
        self.field = field
        self.value = holder if field == "control" else value


class ControlAuthority:
    """Who is in control, since when; thread-safe (handlers run on the event loop and in threads).

    journal : ``record(kind, source, message, data)`` (server/persistence/journal.py).
    state : the console's state now (for the idle release: only at rest).
    idle_s : seconds without a command from the holder, at rest, after which control is released.
    """

    def __init__(self, journal, state: Callable[[], str], idle_s: float, clock: Callable[[], float] = time.time,
                 *, arm_required: bool = False, arm_timeout_s: float = 30.0,
                 halt_reason: Callable[[], str | None] = lambda: None):
        self.journal = journal
        self.state = state
        self.halt_reason = halt_reason
        self.idle_s = idle_s
        self.clock = clock
        self.arm_required = arm_required
        self.arm_timeout_s = arm_timeout_s
        self._lock = threading.Lock()
        self._holder: str | None = None
        self._since: float | None = None
        self._last: float | None = None   # the holder's last command (clock)
        self._rest_since: float | None = None
        self._armed_until: float | None = None   # the holder's arm, until (clock)
        self.version = 0

    # --- reading -------------------------------------------------------------------------------

    def status(self) -> dict:
        self.expire()
        with self._lock:
            return self._status_locked()

    def snapshot(self) -> dict:
        """What is kept across a restart (server/persistence/kept_state.py): holder, since, last command."""
        with self._lock:
            return {"holder": self._holder, "since": self._since, "last_command": self._last,
                    "rest_since": self._rest_since}

    def restore(self, kept: dict) -> bool:
        """Take back the holder a previous console process had (``snapshot``'s dict); the idle
        release counts on from their last command. Never armed. Returns whether a holder came back."""
        holder = kept.get("holder")
        if not isinstance(holder, str) or not holder:
            return False
        now = self.clock()
        last = _time_or(kept.get("last_command"), now)
        with self._lock:
            self._holder = holder
            self._since = _time_or(kept.get("since"), last)
            self._last = last
            self._rest_since = _time_or(kept.get("rest_since"), None)
            self._armed_until = None
            self.version += 1
        self.journal.record("command", "cli", f"control restored to {holder} (held before the console restarted)",
                            {"control": "restore", "user": holder, "held_since": self._since})
        return True

    @property
    def holder(self) -> str | None:
        return self._holder

    def expire(self) -> None:
        """Release control after ``idle_s`` without a command from the holder, at rest."""
        if self._holder is None:
            return
        state = _state_of(self.state)  # None while the loop is being restarted: no release then
        at_rest = state in RESTING_STATES
        now = self.clock()
        with self._lock:
            if self._holder is None:
                return
            if self._armed_until is not None and (now >= self._armed_until or state == "halted"):
                self._armed_until = None
                self.version += 1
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
        self._armed_until = None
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
        now = self.clock()
        armed = self._armed_until is not None and now < self._armed_until
        return {"holder": self._holder, "since": self._since, "last_command": self._last,
                "idle_release_s": self.idle_s, "armed": armed, "armed_until": self._armed_until if armed else None,
                "armed_left_s": self._armed_until - now if armed else None,
                "arm_required": self.arm_required, "arm_timeout_s": self.arm_timeout_s}

    # --- arming (live hardware) and hand-over --------------------------------------------------

    def arm(self, user: User) -> dict:
        """Arm for one motion command, for ``arm_timeout_s``: the holder only (409 otherwise, and
        while the platform is halted). Journaled."""
        self.expire()
        if _state_of(self.state) == "halted":
            raise ControlRefused("halted: reset the halt first (POST /api/halt/reset), then arm", self._holder,
                                 field="state", value="halted")
        with self._lock:
            if self._holder != user.name:
                holder = self._holder
                raise ControlRefused(f"{user.name} is not in control (" + (f"{holder} is" if holder else "nobody is")
                                     + "): only the holder may arm (take control first: POST /api/control/take)",
                                     holder)
            now = self.clock()
            self._last = now
            self._armed_until = now + self.arm_timeout_s
            self.version += 1
            answer = self._status_locked()
        self.journal.record("command", "rest", f"armed by {user.name} for one motion command "
                            f"({self.arm_timeout_s:g} s)", {"control": "arm", "user": user.name,
                                                              "until": answer["armed_until"]})
        return answer

    def disarm(self) -> None:
        """Drop the arm (a halt or its reset)."""
        with self._lock:
            if self._armed_until is not None:
                self._armed_until = None
                self.version += 1

    @contextlib.contextmanager
    def motion(self, user: User, what: str) -> Iterator[None]:
        """A motion command: ``require`` and, on live hardware, the arm, taken on entry (409
        ``NOT_ARMED`` without one) and given back when the command is refused (an exception)."""
        self.require(user, what)
        if not self.arm_required:
            yield
            return
        with self._lock:
            until = self._armed_until
            armed = until is not None and self.clock() < until and self._holder == user.name
            self._armed_until = None
            if armed:
                self.version += 1
        if not armed:
            if _state_of(self.state) == "halted":   # the halt is what stands in the way first
                raise ControlRefused(f"{what}: halted ({_state_of(self.halt_reason) or 'no reason given'}); reset "
                                     f"the halt (POST /api/halt/reset), then arm", self._holder, field="state",
                                     value="halted")
            raise ControlRefused(NOT_ARMED, self._holder, field="armed", value=False)
        try:
            yield
        except BaseException:
            with self._lock:
                if self._holder == user.name and self.clock() < until:
                    self._armed_until = until
                    self.version += 1
            raise
        self.journal.record("command", "rest", f"arm used by {user.name}: {what}",
                            {"control": "arm used", "user": user.name, "command": what})

    def hand_over(self, user: User, to: User) -> dict:
        """Make ``to`` (an operator or engineer, checked by the caller) the holder: by the holder,
        or by an engineer (409 otherwise). Journaled with both names."""
        self.expire()
        with self._lock:
            previous = self._holder
            if previous != user.name and not user.may("engineer"):
                raise ControlRefused(f"{user.name} is not in control (" + (f"{previous} is" if previous else
                                     "nobody is") + "): only the holder or an engineer may hand control over",
                                     previous)
            self._set(to.name)
            answer = self._status_locked()
        self.journal.record("command", "rest", f"control handed over from {previous or 'nobody'} to {to.name} "
                            f"by {user.name}", {"control": "hand over", "user": user.name, "from": previous,
                                                "to": to.name, "role": to.role})
        return answer


def _clock(t: float | None) -> str:
    return time.strftime("%H:%M:%S", time.localtime(t)) if t else "?"


def _state_of(state: Callable[[], str]) -> str | None:
    try:
        return state()
    except Exception:  # the loop is being restarted
        return None


def _time_or(value, default):
    """A kept unix time (a finite positive number), else ``default``."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < 1e11:
        return float(value)
    return default
