"""Timing claims judged against the host's measured scheduling noise.

A shared machine's host pauses a process now and then (tens of milliseconds, nothing to do with
the console): an absolute limit asserted on every sample, or on a p99 of a few dozen, fails on
those pauses, not on the console. Here a latency claim is two statistics over repeated trials:

- the median of the samples is within the product's limit (rare host pauses do not move it);
- the p99 is within the limit plus the worst lateness that a reference timer probe, running in
  this process for the same span, measured in the host's scheduling (whatever delayed the
  probe's wake-ups delayed the samples as much).

The absolute figures (p99 of the halt answer on a quiet machine) are the benches' to print
(bench/bench_halt.py, bench/bench_loop.py)."""
from __future__ import annotations

import contextlib
import math
import os
import statistics
import threading
import time

#: The product's limit for the answer to a halt, seen from a client on loopback.
HALT_ANSWER_S = 0.050


def p99(values: list[float]) -> float:
    ordered = sorted(values)
    k = (len(ordered) - 1) * 0.99
    lo, hi = math.floor(k), math.ceil(k)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


@contextlib.contextmanager
def measuring_priority():
    """The calling thread at nice -10 while measuring (where permitted): on a machine busy with
    other work it measures the console, not its own wait for a CPU."""
    try:
        before = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, -10)
    except OSError:
        yield
        return
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, before)


class NoiseProbe:
    """The reference timer probe: a thread that sleeps `period` s again and again and records by
    how much each wake-up came late (``lateness``, s), at the process's normal priority (as the
    console's own processes run). A context manager; ``worst`` is the largest lateness seen."""

    def __init__(self, period: float = 0.002):
        self.period = period
        self.lateness: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="noise-probe", daemon=True)
        self._nice = os.getpriority(os.PRIO_PROCESS, os.getpid())

    def _run(self) -> None:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, self._nice)
        while not self._stop.is_set():
            t0 = time.perf_counter()
            time.sleep(self.period)
            self.lateness.append(max(0.0, time.perf_counter() - t0 - self.period))

    def start(self) -> "NoiseProbe":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2)

    def __enter__(self) -> "NoiseProbe":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def worst(self) -> float:
        return max(self.lateness, default=0.0)

    @property
    def stolen(self) -> float:
        """The summed lateness, s: the time the host kept this process from running."""
        return sum(self.lateness)

    def summary(self) -> str:
        if not self.lateness:
            return "no probe samples"
        return (f"host noise over {len(self.lateness)} probe wake-ups: median {statistics.median(self.lateness) * 1e3:.2f} ms, "
                f"p99 {p99(self.lateness) * 1e3:.1f} ms, worst {self.worst * 1e3:.1f} ms")


def within(elapsed: float, limit: float, probe: NoiseProbe) -> bool:
    """One sample's claim: `elapsed` within `limit` plus the worst host lateness seen so far."""
    return elapsed <= limit + probe.worst


def assert_latencies(samples: list[float], limit: float, probe: NoiseProbe, what: str = "halt answer") -> None:
    """The median of `samples` within `limit`; their p99 within `limit` + the probe's worst
    lateness over the same span (see the module's docstring)."""
    assert samples, f"no {what} was timed"
    median, high = statistics.median(samples), p99(samples)
    figures = (f"{what}: median {median * 1e3:.1f} ms, p99 {high * 1e3:.1f} ms over {len(samples)} trials; "
               f"{probe.summary()}")
    print(figures)
    assert median <= limit, f"{what} median over {limit * 1e3:.0f} ms: {figures}"
    assert high <= limit + probe.worst, (f"{what} p99 over {limit * 1e3:.0f} ms + the worst host lateness "
                                         f"({probe.worst * 1e3:.1f} ms): {figures}")
