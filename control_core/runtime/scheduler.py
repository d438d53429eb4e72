"""The loop's real-time schedule and its timing figures.

:class:`Scheduler` runs cycles on absolute deadlines (or at the pace of a device that sets the
cycle) and keeps the lateness of the cycle about to run for the stall rule; :class:`DutyBudget`
keeps the loop's thread from being busy for more than a share of the time; :class:`Timing`
keeps the periods and lateness (jitter) over a window; :class:`LogThrottle` keeps a failure that
recurs every cycle from flooding the log.
"""
from __future__ import annotations

import math
import time
from collections import deque
from typing import Callable

import numpy as np
import numpy.ma  # noqa: F401  np.median imports it at its first call: here, not in the cycle that ends the first run

__all__ = ["Timing", "Window", "Scheduler", "DutyBudget", "LogThrottle", "LOG_REPEAT_S", "LATENCY_WINDOW", "DUTY_MAX",
           "DUTY_BURST_S"]

#: Repeats of one failure are logged at most once per this many seconds (with their count).
LOG_REPEAT_S = 10.0
#: Streamed targets whose latency is kept (GET /api/timing, motion.stream).
LATENCY_WINDOW = 1000
#: The largest share of wall time the loop's cycles keep its thread busy, over any stretch of
#: time (docs/SPEC.md section 15). Linux runs SCHED_FIFO threads for at most
#: kernel.sched_rt_runtime_us of every kernel.sched_rt_period_us on a CPU (95 % by default) and
#: then stops them for the rest of that period, a stall of tens of ms; cycles that take about a
#: period (1 kHz on a busy machine) would get there. Held under it, with room for the loop's
#: helper threads, such a loop rests between cycles instead: later cycles, overruns, no freeze.
DUTY_MAX = 0.8
#: How much busy time (s) the loop may spend ahead of DUTY_MAX: a stretch of long cycles shorter
#: than about half a second is not held back, and no second holds more than DUTY_MAX · 1 s plus
#: this (90 %), under the kernel's budget.
DUTY_BURST_S = 0.1


class DutyBudget:
    """The loop thread's busy time held at most `share` of the wall time: over any stretch of
    wall time T, the cycles' busy time is at most ``share · T + burst_s``. Every cycle earns
    ``share`` of the wall time since the previous cycle's end and spends its own duration
    (:meth:`spent`); the next cycle starts no earlier than :meth:`earliest`."""

    def __init__(self, share: float = DUTY_MAX, burst_s: float = DUTY_BURST_S):
        if not (0.0 < share < 1.0 and math.isfinite(burst_s) and burst_s >= 0.0):
            raise ValueError(f"duty share must be in (0, 1) and burst_s >= 0, got {share!r}, {burst_s!r}")
        self.share, self.burst_s = float(share), float(burst_s)
        self.credit = self.burst_s        # s of busy time that may be spent ahead of the share
        self.last_end: float | None = None
        self.rests = 0                    # cycles started later than their deadline to keep the share

    def earliest(self) -> float:
        """The earliest start (s, the cycles' clock) of the next cycle that keeps the share."""
        if self.last_end is None or self.credit >= 0.0:
            return -math.inf
        return self.last_end - self.credit / self.share

    def spent(self, start: float, end: float) -> None:
        """A cycle ran from `start` to `end` (s)."""
        since = end - (start if self.last_end is None else self.last_end)
        self.credit = min(self.burst_s, self.credit + self.share * since - (end - start))
        self.last_end = end


class LogThrottle:
    """The first occurrence of each kind of trouble is logged; repeats are counted and summarised
    at most once every `interval_s` seconds, so an error that recurs every cycle cannot flood the log."""

    def __init__(self, interval_s: float = LOG_REPEAT_S):
        self.interval_s = interval_s
        self._seen: dict[object, list] = {}   # key -> [time of the last line, repeats since]

    def check(self, key: object) -> int | None:
        """None: stay quiet; 0: first occurrence (log it in full); n > 0: log a summary of n repeats."""
        now = time.monotonic()
        entry = self._seen.get(key)
        if entry is None:
            if len(self._seen) > 256:
                self._seen.clear()
            self._seen[key] = [now, 0]
            return 0
        entry[1] += 1
        if now - entry[0] < self.interval_s:
            return None
        repeats, entry[0], entry[1] = entry[1], now, 0
        return repeats


class Window:
    """The last `size` values of a series, in a ring of floats allocated once: appending allocates
    nothing, and the figures over it are taken from one array (no conversion of a Python
    sequence), so a run's end inside a control cycle costs little."""

    def __init__(self, size: int):
        self._a = np.zeros(int(size))
        self.count = 0        # values appended in all

    def append(self, value: float) -> None:
        self._a[self.count % self._a.shape[0]] = value
        self.count += 1

    def __len__(self) -> int:
        return min(self.count, self._a.shape[0])

    def last(self, n: int | None = None) -> np.ndarray:
        """A copy of the last `n` values (all kept: None), oldest first."""
        size, kept = self._a.shape[0], len(self)
        n = kept if n is None else max(0, min(int(n), kept))
        end = self.count % size if self.count >= size else self.count
        if n <= end:
            return self._a[end - n:end].copy()
        return np.concatenate((self._a[size - (n - end):], self._a[:end]))


def percentiles(values: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """The `qs` percentiles (0-100) of `values` with linear interpolation between the order
    statistics (numpy.percentile's default), from one sort: numpy.percentile itself costs several
    times the sort at a window's size."""
    a = np.sort(values)
    last = a.shape[0] - 1
    out = []
    for q in qs:
        pos = q / 100.0 * last
        lo = int(pos)
        hi = min(lo + 1, last)
        out.append(float(a[lo] + (pos - lo) * (a[hi] - a[lo])))
    return out


class Timing:
    """Period, jitter (start time minus deadline) and overruns of the real-time schedule."""

    def __init__(self, window: int = 6000):
        self.periods = Window(window)
        self.jitters = Window(window)
        self.overruns = 0
        self.stalls = 0
        self.cycles = 0
        self.last_start: float | None = None
        self._cached: tuple[int, tuple, dict] | None = None
        #: The console's own stream latency, s: a target's arrival (listener, websocket) to the cycle
        #: whose valve command first uses it, the last LATENCY_WINDOW targets.
        self.latencies: deque = deque(maxlen=LATENCY_WINDOW)
        self.latency_notes = 0
        self._latency_cached: dict = {}

    def note_latency(self, seconds: float) -> None:
        self.latencies.append(max(0.0, float(seconds)))
        self.latency_notes += 1

    def latency(self, n: int | None = None, max_age_notes: int = 10, empty: bool = False) -> dict:
        """Stream latency p50/p99/max (ms) over the last ``n`` targets (all kept: None), and the
        count; recomputed at most every ``max_age_notes`` targets (read by every telemetry frame).
        ``empty``: the figures of no target (null, count 0)."""
        if empty or not self.latencies:
            return {"latency_ms_p50": None, "latency_ms_p99": None, "latency_ms_max": None, "latency_n": 0}
        cached = self._latency_cached.get(n)
        if cached is not None and self.latency_notes - cached[0] < max_age_notes:
            return dict(cached[1])
        a = sorted(list(self.latencies)[-n:] if n else self.latencies)
        last = len(a) - 1
        out = {"latency_ms_p50": a[round(0.5 * last)] * 1e3, "latency_ms_p99": a[round(0.99 * last)] * 1e3,
               "latency_ms_max": a[-1] * 1e3, "latency_n": len(a)}
        if len(self._latency_cached) > 8:    # a stream's own count grows to its window: few keys kept
            self._latency_cached.clear()
        self._latency_cached[n] = (self.latency_notes, out)
        return dict(out)

    def note(self, start: float, deadline: float) -> None:
        if self.last_start is not None:
            self.periods.append(start - self.last_start)
        self.last_start = start
        self.jitters.append(max(0.0, start - deadline))
        self.cycles += 1

    def summary(self, period: float, max_age_cycles: int = 25) -> dict:
        """Timing over the window; recomputed at most every `max_age_cycles` cycles (percentiles
        over the whole window are too costly to redo for every telemetry frame)."""
        cached = self._cached
        if (cached is not None and self.cycles - cached[0] < max_age_cycles
                and cached[1] == (self.overruns, self.stalls)):
            return {**cached[2], **self.latency()}
        out = self._compute(period)
        self._cached = (self.cycles, (self.overruns, self.stalls), out)
        return {**out, **self.latency()}

    def _compute(self, period: float) -> dict:
        j = self.jitters.last() * 1e3 if len(self.jitters) else np.zeros(1)
        periods = self.periods.last() if len(self.periods) else np.full(1, period)
        p50, p99 = percentiles(j, (50, 99))
        return {"period_ms": percentiles(periods, (50,))[0] * 1e3, "jitter_ms_p50": float(p50),
                "jitter_ms_p99": float(p99), "jitter_ms_max": float(j.max()),
                "gap_ms_max": float(periods.max()) * 1e3, "overruns": self.overruns, "stalls": self.stalls,
                "cycles": self.cycles}

    def recent(self, n: int) -> dict:
        """Jitter p50/p99/max (ms) over the last `n` cycles (at most the window)."""
        if not len(self.jitters):
            return {"jitter_ms_p50": 0.0, "jitter_ms_p99": 0.0, "jitter_ms_max": 0.0}
        j = self.jitters.last(max(1, int(n))) * 1e3
        p50, p99 = percentiles(j, (50, 99))
        return {"jitter_ms_p50": float(p50), "jitter_ms_p99": float(p99), "jitter_ms_max": float(j.max())}


class Scheduler:
    """When cycles run. Outside :meth:`run` (a caller stepping by hand) nothing is scheduled:
    ``wall_period`` is None and there is no stall.

    wall_period : s of wall time per cycle while running. real_time : the wall period is the
    control period (not faster). late_s : the lateness of the cycle about to run, s (taken by
    :meth:`take_lateness`). t_frame : when the current cycle's frame was read (perf_counter).
    """

    def __init__(self, dt: float, timing: Timing):
        self.dt = dt
        self.timing = timing
        self.wall_period: float | None = None
        self.real_time = False
        self.late_s = 0.0
        self.t_frame = 0.0
        self.budget: DutyBudget | None = None   # the last real-time run's (its rests)

    def take_lateness(self) -> float:
        late, self.late_s = self.late_s, 0.0
        return late

    def run(self, stop, step: Callable[[], None], paces: Callable[[], bool], max_cycles: int | None = None,
            period: float | None = None) -> None:
        """Call `step` on absolute deadlines every `period` s (default: the control period) until
        `stop` is set or `max_cycles` ran. A cycle that starts more than one period late is an
        overrun: the missed deadlines are skipped, not burst through. On real time, a cycle waits
        past its deadline when the cycles before it used up the thread's `DutyBudget`. While
        `paces()` is true the device's clock sets the cycle (its read returns at the frame's
        arrival)."""
        period = self.dt if period is None else float(period)
        self.wall_period = period
        self.real_time = period >= self.dt * (1.0 - 1e-9)
        timing = self.timing
        budget = self.budget = DutyBudget() if self.real_time else None
        t0 = time.perf_counter()
        n = 0
        try:
            while not stop.is_set() and (max_cycles is None or n < max_cycles):
                if paces():   # may change once the device answers
                    step()
                    self._note_paced(period)
                    n += 1
                    continue
                deadline = t0 + n * period
                wake = deadline
                if budget is not None and budget.earliest() > deadline:
                    wake = budget.earliest()
                    budget.rests += 1
                now = time.perf_counter()
                if wake > now:
                    time.sleep(wake - now)
                    now = time.perf_counter()
                timing.note(now, deadline)
                late = now - deadline
                if late > period:
                    timing.overruns += 1
                    n += int(late // period)   # skip the missed deadlines; no burst
                self.late_s = late
                step()
                if budget is not None:
                    budget.spent(now, time.perf_counter())
                n += 1
        finally:
            self.wall_period = None
            self.real_time = False
            self.late_s = 0.0

    def _note_paced(self, period: float) -> None:
        """Jitter of a device-paced cycle: the frame's lateness after one period from the previous
        one; a gap of more than 1.5 periods is an overrun."""
        timing = self.timing
        start = self.t_frame
        last = timing.last_start
        expected = start if last is None else last + period
        if last is not None and start - last > 1.5 * period:
            timing.overruns += 1
        timing.note(start, expected)
