"""The loop's thread is never busy for more than `DUTY_MAX` of the time (control_core/runtime/scheduler.py
`DutyBudget`, docs/SPEC.md section 15): Linux stops a SCHED_FIFO thread that used up
kernel.sched_rt_runtime_us of a kernel.sched_rt_period_us (95 % of each second by default) for the
rest of that second, so cycles that take about a period must rest between them instead (later
cycles and overruns, counted), never run into the kernel's freeze of tens of ms."""
from __future__ import annotations

import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.runtime.scheduler import DUTY_BURST_S, DUTY_MAX, DutyBudget, Scheduler, Timing


def schedule(cycle_s: float, period: float, count: int) -> list[tuple[float, float]]:
    """(start, end) of `count` cycles of `cycle_s` each on deadlines `period` apart, with an exact
    clock: each starts at its deadline or the budget's earliest start, whichever is later, and a
    cycle more than a period late skips the missed deadlines (as Scheduler.run does)."""
    budget = DutyBudget()
    out, n = [], 0
    while len(out) < count:
        deadline = n * period
        start = max(deadline, budget.earliest(), out[-1][1] if out else 0.0)
        late = start - deadline
        if late > period:
            n += int(late // period)
        end = start + cycle_s
        budget.spent(start, end)
        out.append((start, end))
        n += 1
    return out


def busy_within(cycles: list[tuple[float, float]], a: float, b: float) -> float:
    return sum(max(0.0, min(e, b) - max(s, a)) for s, e in cycles)


@pytest.mark.parametrize("cycle_periods", [0.9, 1.2, 2.5])
def test_cycles_of_about_a_period_or_more_keep_the_thread_busy_at_most_the_share(cycle_periods):
    """At 1 kHz, cycles of 0.9, 1.2 and 2.5 ms (a loaded machine): over every second the thread is
    busy at most DUTY_MAX of it, plus the burst allowance, under the kernel's 95 %."""
    period = 0.001
    cycles = schedule(cycle_periods * period, period, 5000)
    for a in (0.0, 1.0, 2.0, 3.0):
        if cycles[-1][1] < a + 1.0:
            break
        busy = busy_within(cycles, a, a + 1.0)
        assert busy <= DUTY_MAX * 1.0 + DUTY_BURST_S + cycle_periods * period
        assert busy / 1.0 < 0.95
    # In the long run the share itself (the burst spent once).
    span = cycles[-1][1] - cycles[0][0]
    assert 0.7 * span <= busy_within(cycles, 0.0, span) <= DUTY_MAX * span + DUTY_BURST_S + cycle_periods * period


@settings(deadline=None, max_examples=40)
@given(cycle_periods=st.floats(0.01, 0.75))
def test_cycles_under_the_share_are_never_held_back(cycle_periods):
    """Cycles that keep the thread busy less than DUTY_MAX of a period start at their deadlines."""
    period = 0.001
    cycles = schedule(cycle_periods * period, period, 1500)
    assert all(s == pytest.approx(k * period, abs=1e-12) for k, (s, _) in enumerate(cycles))


def test_a_burst_of_long_cycles_within_the_allowance_is_not_held_back():
    """A few long cycles (a run's first cycles, a host pause inside one) are not delayed: 30 ms of
    busy time in a row fits the allowance."""
    budget = DutyBudget()
    t = 0.0
    for _ in range(10):
        assert budget.earliest() <= t
        budget.spent(t, t + 0.003)
        t += 0.003
    assert budget.rests == 0 and budget.earliest() <= t


@pytest.mark.parametrize("share, burst", [(0.0, 0.05), (1.0, 0.05), (1.5, 0.05), (-0.2, 0.05), (0.8, -1.0),
                                          (float("nan"), 0.05), (0.8, float("nan")), (0.8, float("inf"))])
def test_a_budget_that_could_not_hold_the_thread_back_is_refused(share, burst):
    with pytest.raises(ValueError, match="duty share"):
        DutyBudget(share, burst)


def test_the_real_schedule_rests_a_loop_whose_cycles_outlast_the_period():
    """Scheduler.run with cycles that spin 1.5 periods (2 ms period): the thread's busy share over
    the whole run stays within DUTY_MAX (plus the allowance and one cycle), the rests and the
    overruns are counted. A loaded machine only lengthens the sleeps, never the share."""
    period = 0.002
    timing = Timing()
    sched = Scheduler(period, timing)
    spans: list[tuple[float, float]] = []

    def step() -> None:
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 1.5 * period:
            pass
        spans.append((t0, time.perf_counter()))

    stop = threading.Event()
    sched.run(stop, step, lambda: False, max_cycles=300)
    span = spans[-1][1] - spans[0][0]
    busy = sum(e - s for s, e in spans)
    longest = max(e - s for s, e in spans)
    assert busy <= DUTY_MAX * span + DUTY_BURST_S + longest
    assert sched.budget.rests > 0 and timing.overruns > 0


@pytest.mark.timing
def test_under_sched_fifo_a_saturated_loop_is_never_frozen_by_the_kernel():
    """A 1 kHz schedule whose cycles spin 1.2 periods, for 4 s in a SCHED_FIFO thread: without
    the budget the thread is busy 96 % of the time and Linux's real-time throttling freezes it
    for the rest of each second (gaps of 45-55 ms, one a second); with it, at most one gap over
    30 ms in the whole run (a host pause), the busy share within DUTY_MAX and the allowance."""
    period, seconds = 0.001, 4.0
    starts: list[float] = []
    outcome: dict = {}

    def step() -> None:
        t0 = time.perf_counter()
        starts.append(t0)
        while time.perf_counter() - t0 < 1.2 * period:
            pass

    def body() -> None:
        import os
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except (AttributeError, OSError) as exc:
            outcome["skip"] = str(exc)
            return
        stop = threading.Event()
        threading.Timer(seconds, stop.set).start()
        Scheduler(period, Timing()).run(stop, step, lambda: False)

    th = threading.Thread(target=body)
    th.start()
    th.join(seconds + 10)
    if "skip" in outcome:
        pytest.skip(f"SCHED_FIFO not allowed: {outcome['skip']}")
    gaps = [b - a for a, b in zip(starts, starts[1:])]
    assert sum(1 for g in gaps if g > 0.030) <= 1, sorted(gaps)[-5:]
    span = starts[-1] + 1.2 * period - starts[0]
    assert len(starts) * 1.2 * period <= DUTY_MAX * span + DUTY_BURST_S + 0.01
