"""The part both I/O-unit stand-ins share (control_core.hardware.sim.unit_platform): valves, one
platform period at a time, the latched platform fault, the command watchdog, the tick schedule.
Against a test double of the platform, no sockets and no sleeping (times are given)."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.hardware.interface import Driver, SensorFrame
from control_core.hardware.sim.unit_platform import MAX_CATCH_UP, StandIn, TickSchedule, UnitPlatform


class Platform(Driver):
    """ξ grows by u·0.01 per read; raises from read number `fail_at` on."""

    def __init__(self, fail_at: int | None = None):
        self.u = np.zeros(6)
        self.xi = np.zeros(6)
        self.n = 0
        self.fail_at = fail_at
        self.writes: list[np.ndarray] = []
        self.safe_calls = 0

    def read(self) -> SensorFrame:
        if self.fail_at is not None and self.n + 1 >= self.fail_at:
            raise RuntimeError("link 3 outside its range")
        self.n += 1
        self.xi = self.xi + 0.01 * self.u
        return SensorFrame(self.n, self.n * 0.01, 0.2 * self.xi, np.zeros(3))

    def write(self, u) -> None:
        self.u = np.asarray(u, dtype=float).copy()
        self.writes.append(self.u)

    def safe(self) -> None:
        self.safe_calls += 1
        self.write(np.zeros(6))

    def truth(self) -> dict:
        return {"xi": self.xi.tolist()}


def test_valves_reach_the_platform_and_views_are_copies():
    """Valves set are written to the platform; the view is a copy (a caller cannot change them)."""
    drv = Platform()
    unit = UnitPlatform(drv, 0.05)
    unit.set_valves([1, 2, 3, 4, 5, 6], True)
    assert unit.enabled and drv.u.tolist() == [1, 2, 3, 4, 5, 6]
    view = unit.valves
    view[:] = 9.0
    assert unit.valves.tolist() == [1, 2, 3, 4, 5, 6]
    unit.zero_valves()
    assert not unit.enabled and np.all(drv.u == 0)


def test_a_step_advances_one_period_and_keeps_the_sample():
    """advance(): one read of the platform per step, its sample (and, asked for, its truth)."""
    drv = Platform()
    unit = UnitPlatform(drv, 0.05, record_truth=True)
    unit.set_valves(np.full(6, 2.0), True)
    assert unit.step() and unit.step()
    assert unit.steps == 2 and drv.n == 2
    np.testing.assert_allclose(unit.sample[0], 0.2 * 0.04)
    assert unit.sample_truth == {"xi": pytest.approx([0.04] * 6)}


def test_a_platform_that_refuses_is_a_latched_fault_with_valves_zero():
    """Fault: the step that raises leaves the valves zero and the fault named; not counted."""
    drv = Platform(fail_at=2)
    unit = UnitPlatform(drv, 0.05)
    unit.set_valves(np.full(6, 3.0), True)
    assert unit.step()
    assert not unit.step()
    assert unit.fault == "RuntimeError: link 3 outside its range"
    assert unit.steps == 1 and not unit.enabled and np.all(drv.u == 0)


def test_watchdog_arms_on_a_command_and_trips_after_its_time():
    """Watchdog: not armed before a command; armed, it trips watchdog_s after the last one
    (valves zero, the time since the command kept) and stays tripped until cleared."""
    drv = Platform()
    unit = UnitPlatform(drv, 0.05)
    assert not unit.watchdog_expired(100.0) and unit.watchdog_deadline() is None
    unit.feed(10.0)
    unit.set_valves(np.ones(6), True)
    assert unit.watchdog_deadline() == pytest.approx(10.05)
    assert not unit.watchdog_expired(10.049)
    assert unit.watchdog_expired(10.05)
    unit.trip(10.06)
    assert unit.tripped and not unit.enabled and np.all(drv.u == 0)
    assert unit.last_trip_after_s == pytest.approx(0.06)
    assert not unit.watchdog_expired(11.0) and unit.watchdog_deadline() is None
    unit.clear_trip()
    unit.feed(11.0)
    assert not unit.tripped and unit.watchdog_deadline() == pytest.approx(11.05)
    unit.disarm()
    assert not unit.armed and not unit.watchdog_expired(20.0)


@pytest.mark.parametrize("bad", [0.0, -0.01, float("nan"), float("inf")])
def test_a_watchdog_time_that_is_not_finite_positive_is_refused(bad):
    """Bad input: watchdog_s must be a finite number > 0 s; the message names it."""
    with pytest.raises(ValueError, match="watchdog_s"):
        UnitPlatform(Platform(), bad)


def test_make_safe_zeroes_the_valves_and_calls_the_platform_safe():
    drv = Platform()
    unit = UnitPlatform(drv, 0.05)
    unit.set_valves(np.ones(6), True)
    unit.make_safe()
    assert drv.safe_calls == 1 and not unit.enabled and np.all(unit.valves == 0)


def test_tick_schedule_runs_the_ticks_behind_or_restarts_when_far_behind():
    """Schedule: absolute deadlines; a few periods behind, every tick is run (late ones flagged);
    more than MAX_CATCH_UP behind, the periods are counted and the schedule restarts from now."""
    ticks = TickSchedule(0.01, 1.0)
    assert not ticks.due(0.999) and ticks.due(1.0)
    now = 1.0 + 0.01 * 3 + 0.001           # three periods late
    assert ticks.catch_up(now) == 0
    run, late = 0, 0
    while ticks.due(now):
        late += ticks.late(now)
        run += 1
        ticks.advance()
    assert run == 4 and late == 3 and ticks.next_tick == pytest.approx(1.04)
    far = ticks.next_tick + 0.01 * (MAX_CATCH_UP + 2) + 0.001
    assert ticks.catch_up(far) == MAX_CATCH_UP + 2
    assert ticks.next_tick == far and ticks.due(far) and not ticks.late(far)


def test_a_stand_in_shows_its_platform_and_is_a_context_manager():
    """StandIn: valves, fault and the last trip come from its platform; ``with`` starts and stops."""
    calls = []

    class Unit(StandIn):
        def __init__(self):
            self.platform = UnitPlatform(Platform(), 0.05)

        def start(self):
            calls.append("start")
            self._thread = object()
            return self

        def stop(self):
            calls.append("stop")

    with Unit() as unit:
        unit.platform.set_valves(np.ones(6), True)
        unit.platform.fail("test fault")
        assert unit.fault == "test fault" and np.all(unit.valves == 0) and unit.last_trip_after_s is None
    assert calls == ["start", "stop"]
