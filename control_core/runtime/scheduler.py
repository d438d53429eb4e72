"""The loop's real-time schedule and its timing figures.

:class:`Scheduler` runs cycles on absolute deadlines (or at the pace of a device that sets the
cycle) and keeps the lateness of the cycle about to run for the stall rule; :class:`Timing`
keeps the periods and lateness (jitter) over a window; :class:`LogThrottle` keeps a failure that
recurs every cycle from flooding the log.
"""
from __future__ import annotations

import time
from collections import deque
from typing import Callable

import numpy as np
import numpy.ma  # noqa: F401  np.median imports it at its first call: here, not in the cycle that ends the first run

__all__ = ["Timing", "Scheduler", "LogThrottle", "LOG_REPEAT_S", "LATENCY_WINDOW"]

#: Repeats of one failure are logged at most once per this many seconds (with their count).
LOG_REPEAT_S = 10.0
#: Streamed targets whose latency is kept (GET /api/timing, motion.stream).
LATENCY_WINDOW = 1000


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


class Timing:
    """Period, jitter (start time minus deadline) and overruns of the real-time schedule."""

    def __init__(self, window: int = 6000):
        self.periods = deque(maxlen=window)
        self.jitters = deque(maxlen=window)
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
        j = np.fromiter(self.jitters, float) * 1e3 if self.jitters else np.zeros(1)
        periods = np.fromiter(self.periods, float) if self.periods else np.full(1, period)
        return {"period_ms": float(np.median(periods)) * 1e3, "jitter_ms_p50": float(np.percentile(j, 50)),
                "jitter_ms_p99": float(np.percentile(j, 99)), "jitter_ms_max": float(j.max()),
                "gap_ms_max": float(periods.max()) * 1e3, "overruns": self.overruns, "stalls": self.stalls,
                "cycles": self.cycles}

    def recent(self, n: int) -> dict:
        """Jitter p50/p99/max (ms) over the last `n` cycles (at most the window)."""
        n = max(1, min(int(n), len(self.jitters)))
        if not self.jitters:
            return {"jitter_ms_p50": 0.0, "jitter_ms_p99": 0.0, "jitter_ms_max": 0.0}
        j = np.fromiter(self.jitters, float)[-n:] * 1e3
        return {"jitter_ms_p50": float(np.percentile(j, 50)), "jitter_ms_p99": float(np.percentile(j, 99)),
                "jitter_ms_max": float(j.max())}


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

    def take_lateness(self) -> float:
        late, self.late_s = self.late_s, 0.0
        return late

    def run(self, stop, step: Callable[[], None], paces: Callable[[], bool], max_cycles: int | None = None,
            period: float | None = None) -> None:
        """Call `step` on absolute deadlines every `period` s (default: the control period) until
        `stop` is set or `max_cycles` ran. A cycle that starts more than one period late is an
        overrun: the missed deadlines are skipped, not burst through. While `paces()` is true the
        device's clock sets the cycle (its read returns at the frame's arrival)."""
        period = self.dt if period is None else float(period)
        self.wall_period = period
        self.real_time = period >= self.dt * (1.0 - 1e-9)
        timing = self.timing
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
                now = time.perf_counter()
                if deadline > now:
                    time.sleep(deadline - now)
                    now = time.perf_counter()
                timing.note(now, deadline)
                late = now - deadline
                if late > period:
                    timing.overruns += 1
                    n += int(late // period)   # skip the missed deadlines; no burst
                self.late_s = late
                step()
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
