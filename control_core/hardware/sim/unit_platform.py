"""What every I/O-unit stand-in does with the simulated platform behind it, whatever its protocol.

The UDP emulator (:mod:`.emulator`) and the Modbus emulator (:mod:`.modbus_emulator`) both hold
a platform (an in-process :class:`~control_core.hardware.interface.Driver` whose ``read()`` advances it
by one period and samples it) and behave like a unit's program:

- :class:`UnitPlatform`: the valve outputs applied to the platform, one period of the platform at
  a time with its sample, a latched platform fault (a step that raised: valves zero; the
  stand-ins step no more), and the unit's command watchdog (armed by the first command, fed by each one, tripped
  when none came for ``watchdog_s``: valves zero until the protocol clears it);
- :class:`StandIn`: what a stand-in shows of its platform (valves, fault, last watchdog trip)
  and its use as a context manager;
- :class:`TickSchedule`: free-running sampling on absolute deadlines, every period, restarted
  from now when it has fallen more than a few periods behind (lockstep stand-ins step once per
  command instead and need no schedule).

Single-threaded: the stand-in's own thread calls both; the properties may be read from any
thread (they return copies or immutable values).
"""
from __future__ import annotations

import logging
import math
import time
from abc import ABC, abstractmethod

import numpy as np

from ..interface import Driver

log = logging.getLogger(__name__)

__all__ = ["UnitPlatform", "TickSchedule", "StandIn", "MAX_CATCH_UP"]

#: Periods a free-running schedule may fall behind before it restarts from now.
MAX_CATCH_UP = 5


class UnitPlatform:
    """The platform behind an I/O unit: valves, steps and samples, a fault, the watchdog.

    driver : in-process Driver; ``read()`` advances the platform by one period and samples it.
    watchdog_s : s, how long without a command before the watchdog trips (> 0).
    record_truth : keep ``driver.truth()`` with every sample (:attr:`sample_truth`).
    """

    def __init__(self, driver: Driver, watchdog_s: float, *, record_truth: bool = False):
        if not (math.isfinite(watchdog_s) and watchdog_s > 0):
            raise ValueError(f"watchdog_s = {watchdog_s!r} s must be a finite number > 0")
        self.driver = driver
        self.watchdog_s = float(watchdog_s)
        self._record_truth = bool(record_truth)
        self._valves = np.zeros(6)
        self.enabled = False
        self.steps = 0
        self.sample: tuple[np.ndarray, np.ndarray] | None = None
        self.sample_time = 0.0
        self.sample_truth: dict | None = None
        self.fault: str | None = None
        self.armed = False
        self.tripped = False
        self.last_command = 0.0
        self.last_trip_after_s: float | None = None

    # ------------------------------------------------------------------ valves
    @property
    def valves(self) -> np.ndarray:
        """The valve outputs applied to the platform now, shape (6,), V."""
        return self._valves.copy()

    def set_valves(self, u, enabled: bool) -> None:
        """Apply valve outputs u (6,) V (``enabled``: the unit's enable line)."""
        self._valves = np.array(u, dtype=float)
        self.enabled = bool(enabled)
        self.driver.write(self._valves.copy())

    def zero_valves(self) -> None:
        """Valves zero and disabled."""
        self.set_valves(np.zeros(6), False)

    def forget_valves(self) -> None:
        """Valves zero and disabled in the unit's state, without writing to the platform (for a
        platform made safe by other means: a stop, a failed thread)."""
        self._valves = np.zeros(6)
        self.enabled = False

    def make_safe(self) -> None:
        """Valves zero and the platform driver's own ``safe()``."""
        self.forget_valves()
        self.driver.safe()

    # ------------------------------------------------------------------ one period
    def advance(self) -> None:
        """One period of the platform with the valves applied now, then its sample (raises what
        the platform raises)."""
        frame = self.driver.read()
        self.steps += 1
        self.sample = (np.asarray(frame.lvdt_v, dtype=float), np.asarray(frame.gyro_v, dtype=float))
        self.sample_time = time.monotonic()
        if self._record_truth:
            self.sample_truth = self.driver.truth()

    def step(self) -> bool:
        """:meth:`advance`, with a platform that refuses (e.g. a pose outside its range) turned
        into the latched :attr:`fault`. True when the platform advanced."""
        try:
            self.advance()
        except Exception as exc:
            self.fail(f"{type(exc).__name__}: {exc}")
            return False
        return True

    def fail(self, why: str) -> None:
        """The simulated platform failed: the fault is latched (no more steps; the latest reason
        kept, the first one logged), valves zero."""
        if self.fault is None:
            log.error("emulator fault: %s", why)
        self.fault = why
        self.zero_valves()

    # ------------------------------------------------------------------ watchdog
    def feed(self, now: float) -> None:
        """A command arrived at monotonic time `now`: the watchdog is armed and fed."""
        self.armed = True
        self.last_command = now

    def watchdog_deadline(self) -> float | None:
        """Monotonic time at which the watchdog trips if no command comes, or None (not armed,
        or already tripped)."""
        if self.armed and not self.tripped:
            return self.last_command + self.watchdog_s
        return None

    def watchdog_expired(self, now: float) -> bool:
        """True when armed, not tripped, and no command came for watchdog_s by `now`."""
        return self.armed and not self.tripped and now - self.last_command >= self.watchdog_s

    def trip(self, now: float | None = None) -> None:
        """Trip the watchdog: valves zero, tripped until :meth:`clear_trip`; with `now`, the time
        from the last command is kept in :attr:`last_trip_after_s`."""
        self.tripped = True
        self.zero_valves()
        if now is not None:
            self.last_trip_after_s = now - self.last_command

    def clear_trip(self) -> None:
        self.tripped = False

    def disarm(self) -> None:
        """Watchdog not armed, not tripped (a unit that restarts)."""
        self.armed = self.tripped = False


class TickSchedule:
    """Free-running sampling on absolute deadlines ``next_tick``, one period apart.

    period : s. first : the monotonic time of the first tick.
    """

    def __init__(self, period: float, first: float):
        self.period = float(period)
        self.next_tick = float(first)

    def due(self, now: float) -> bool:
        """A tick is due at `now`."""
        return self.next_tick <= now

    def catch_up(self, now: float) -> int:
        """Periods missed when the schedule is more than :data:`MAX_CATCH_UP` behind `now` (it
        then restarts from now), else 0 (the ticks behind are run one after the other)."""
        behind = int((now - self.next_tick) / self.period)
        if behind > MAX_CATCH_UP:
            self.next_tick = now
            return behind
        return 0

    def late(self, now: float) -> bool:
        """The due tick is more than a period late at `now`."""
        return now - self.next_tick > self.period

    def advance(self) -> None:
        """The due tick was run: the next one is a period later."""
        self.next_tick += self.period


class StandIn(ABC):
    """Base of the I/O-unit stand-ins: the views of the platform behind them (``self.platform``,
    a :class:`UnitPlatform`) and ``with stand_in:`` = ``start()`` ... ``stop()``. A subclass
    sets ``platform`` and ``_thread`` (None until started) and defines ``start`` and ``stop``."""

    platform: UnitPlatform
    _thread = None

    @abstractmethod
    def start(self):
        """Bind and start serving; returns self."""

    @abstractmethod
    def stop(self) -> None:
        """Stop serving, zero the valves, make the platform safe."""

    def __enter__(self):
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def valves(self) -> np.ndarray:
        """The valve outputs applied to the platform now, shape (6,), V."""
        return self.platform.valves

    @property
    def fault(self) -> str | None:
        """Why the simulated platform failed (valves zero, no more samples served), or None."""
        return self.platform.fault

    @property
    def last_trip_after_s(self) -> float | None:
        """s from the last command (UDP) or heartbeat change (Modbus) to the watchdog zeroing the
        valves, at the last trip; None before any."""
        return self.platform.last_trip_after_s
