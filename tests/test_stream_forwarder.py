"""The websocket's targets reach the loop from a thread of their own (server/api/stream_ws.py,
StreamForwarder): the handler only stamps and queues, so a target's arrival time is when it was
read, not when the loop had answered the one before it. Properties: order and arrival times
kept; the loop's refusals and errors answered to the sender; a full queue never blocks the
handler, drops the target, counts it in the loop's ``dropped`` and tells the sender."""
from __future__ import annotations

import threading

import numpy as np

from control_core.runtime.loop import StateError
from server.api.stream_ws import StreamForwarder
from support.wait import wait_until


class FakeLoop:
    """The two loop commands the forwarder calls; ``gate`` (set: answers at once) holds each call."""

    def __init__(self, answer=None, error: Exception | None = None):
        self.taken: list[tuple] = []
        self.dropped = 0
        self.answer = answer or {"followed": True, "reason": None}
        self.error = error
        self.gate = threading.Event()
        self.gate.set()

    def stream_target(self, pose, source, arrived):
        self.gate.wait(10)
        if self.error is not None:
            raise self.error
        self.taken.append((pose.copy(), source, arrived))
        return self.answer

    def stream_dropped(self, count):
        self.dropped += count


def test_targets_reach_the_loop_in_order_with_their_arrival_times():
    loop = FakeLoop()
    fwd = StreamForwarder(loop.stream_target, loop.stream_dropped)
    replies = []
    try:
        for k in range(50):
            assert fwd.submit(np.full(6, float(k)), "ws:127.0.0.1:1", 100.0 + k * 0.01, replies.append)
        wait_until(lambda: len(loop.taken) == 50, what="50 targets taken")
    finally:
        fwd.stop()
    assert [p[0] for p, _, _ in loop.taken] == [float(k) for k in range(50)]
    assert [a for _, _, a in loop.taken] == [100.0 + k * 0.01 for k in range(50)]
    assert replies == [] and loop.dropped == 0 and fwd.forwarded == 50


def test_a_target_the_loop_does_not_follow_or_refuses_is_answered_with_the_reason():
    outside = FakeLoop(answer={"followed": False, "reason": "link 3 length 98.1 cm beyond 97.0 cm"})
    refused = FakeLoop(error=StateError("not streaming"))
    for loop, reason in ((outside, "link 3 length"), (refused, "not streaming")):
        fwd = StreamForwarder(loop.stream_target, loop.stream_dropped)
        replies = []
        try:
            fwd.submit(np.zeros(6), "ws:127.0.0.1:1", 1.0, replies.append)
            wait_until(lambda: replies, what="the reply")
        finally:
            fwd.stop()
        assert replies[0]["followed"] is False and reason in replies[0]["reason"]


def test_a_full_queue_drops_counts_and_says_so_without_blocking():
    loop = FakeLoop()
    loop.gate.clear()     # the loop does not answer: the queue fills
    fwd = StreamForwarder(loop.stream_target, loop.stream_dropped, capacity=4)
    replies = []
    try:
        accepted = [fwd.submit(np.full(6, float(k)), "ws:127.0.0.1:1", float(k), replies.append) for k in range(10)]
        # One target is with the loop, four wait; the other five are dropped, each answered.
        assert accepted.count(False) >= 5 and len(replies) == accepted.count(False)
        assert all(not r["followed"] and "behind" in r["reason"] for r in replies)
        loop.gate.set()
        wait_until(lambda: len(loop.taken) == accepted.count(True), what="the queued targets taken")
        fwd.submit(np.zeros(6), "ws:127.0.0.1:1", 20.0, replies.append)    # the drops reported with the next
        wait_until(lambda: loop.dropped == accepted.count(False), what="the drops counted in the loop")
    finally:
        fwd.stop()
    taken = [a for _, _, a in loop.taken]
    assert taken == sorted(taken)
