"""When the loop process's helpers work: the telemetry message of each control period is built
and pickled half a cycle after the cycle started, when the loop thread is idle, never at a
deadline (server/loop_host/child.py `publish_time`). The loop's timing figures over its window
(control_core/runtime/scheduler.py `Window`, `percentiles`) are numpy.percentile's, at a fraction
of its cost (a run's end takes them inside a control cycle)."""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.loop_host.child import publish_time

PERIOD = 0.01


def test_mid_cycle_once_per_period_in_real_time():
    # The cycle started at 0; the last message went out at 5.1 ms: the next one mid-way through
    # the next cycle, not in the rest of this one.
    assert publish_time(0.0, 0.0051, PERIOD, PERIOD) == pytest.approx(0.015)
    # The heartbeat moved on (the cycle of 10 ms ran): the same instant.
    assert publish_time(0.010, 0.0051, PERIOD, PERIOD) == pytest.approx(0.015)
    # A first message right after start, the cycle half over: that cycle's middle.
    assert publish_time(0.0, -1.0, PERIOD, PERIOD) == pytest.approx(0.005)


def test_a_stalled_loop_still_gets_one_message_a_period():
    """No heartbeat for 100 ms: the messages go on (the status says what the loop is doing)."""
    assert publish_time(0.0, 0.1051, PERIOD, PERIOD) == pytest.approx(0.115)


def test_faster_than_real_time_still_about_one_message_per_control_period():
    wall = PERIOD / 5
    wake = publish_time(0.0, 0.0011, PERIOD, wall)
    assert wake == pytest.approx(0.011)
    assert wake - 0.0011 >= PERIOD - wall / 2


@given(beat=st.floats(0, 1000), behind=st.floats(0, 2), speed=st.sampled_from([1.0, 2.0, 5.0, 10.0]))
def test_always_mid_cycle_and_never_two_in_one_period(beat, behind, speed):
    wall = PERIOD / speed
    last = beat - behind
    wake = publish_time(beat, last, PERIOD, wall)
    phase = ((wake - beat) / wall) % 1.0
    assert phase == pytest.approx(0.5, abs=1e-6)
    assert wake - last >= PERIOD - wall / 2 - 1e-9
    assert wake - max(beat, last + PERIOD - wall / 2) <= wall + 1e-9  # the first such instant


def test_at_1_khz_one_message_carries_several_cycles_at_most_every_10_ms():
    """The loop process's publisher (a SCHED_FIFO helper) sends at most one message per
    `PUBLISH_MIN_PERIOD_S` whatever the control rate: at 1 kHz the records of about ten cycles ride
    in one message instead of a thousand messages a second, and none is lost."""
    import multiprocessing as mp
    import threading
    import time

    from control_core.config import config_from_dict, load_config
    from server.loop_host.child import PUBLISH_MIN_PERIOD_S, LoopChild, publish_period
    from server.loop_host.shared_state import HaltChannel

    assert publish_period(0.01) == 0.01 and publish_period(0.05) == 0.05
    assert publish_period(0.001) == PUBLISH_MIN_PERIOD_S == 0.01
    doc = load_config().model_dump()
    doc["control"]["rate_hz"] = 1000.0
    cfg = config_from_dict(doc)
    sent: list[tuple[float, int]] = []

    class Pipe:
        def send(self, message) -> None:
            sent.append((time.monotonic(), len(message[0])))

    child = LoopChild(cfg, {"kind": "simulator", "plant": "ideal"}, None, None, Pipe(), None,
                      HaltChannel(mp.get_context("spawn")), 0)
    recorded = []
    child.loop.record_sink = lambda rec: (recorded.append(rec.cycle), child.pending.append(rec))
    child.loop.engage()   # a mode session: every cycle has a record to publish
    loop_thread = threading.Thread(target=child.cycle)
    loop_thread.start()
    publisher = threading.Thread(target=child.publisher)
    publisher.start()
    time.sleep(1.0)
    child.stop.set()
    loop_thread.join(5)
    publisher.join(5)
    span = sent[-1][0] - sent[0][0]
    assert 10 <= len(sent) <= span / PUBLISH_MIN_PERIOD_S + 2
    # Every record is sent (or still pending at the stop): fewer messages, none lost.
    assert sum(n for _, n in sent) + len(child.pending) == len(recorded) > 0


@settings(deadline=None, max_examples=60)
@given(values=st.lists(st.floats(0, 1e3), min_size=1, max_size=300),
       q=st.sampled_from([0.0, 1.0, 37.5, 50.0, 99.0, 100.0]))
def test_percentiles_are_numpys_linear_ones(values, q):
    import numpy as np

    from control_core.runtime.scheduler import percentiles

    assert percentiles(np.array(values), (q,))[0] == pytest.approx(float(np.percentile(values, q)), rel=1e-12, abs=1e-12)


def test_the_window_keeps_the_last_values_oldest_first():
    import numpy as np

    from control_core.runtime.scheduler import Timing, Window

    w = Window(4)
    assert len(w) == 0 and w.last().size == 0
    for k in range(1, 8):
        w.append(float(k))
    assert w.last().tolist() == [4.0, 5.0, 6.0, 7.0] and w.last(2).tolist() == [6.0, 7.0]
    assert w.last(99).tolist() == [4.0, 5.0, 6.0, 7.0] and w.last(0).size == 0
    # The timing summary over a window that wrapped: the figures of the last `window` cycles only.
    t = Timing(window=100)
    for n in range(250):
        t.note(n * 0.01 + (0.005 if n < 150 else 0.001), n * 0.01)
    out = t.summary(0.01)
    assert out["jitter_ms_max"] == pytest.approx(1.0) and out["jitter_ms_p50"] == pytest.approx(1.0)
    assert out["period_ms"] == pytest.approx(10.0) and out["cycles"] == 250
    assert t.recent(10)["jitter_ms_max"] == pytest.approx(1.0)
    assert np.isfinite(list(t.recent(1000).values())).all()
