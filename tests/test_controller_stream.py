"""The stream controller on its own: targets from the bound source followed, others refused,
targets outside the envelope not followed; no target → hold in place, then park (STREAM_LOST,
the park controller takes over)."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.runtime.controllers import ParkController, StreamController
from control_core.runtime.states import Event, StateError
from support.controllers import CFG, DT, NEUTRAL, Follower, make_ctx, path_and_law


def streaming(source=None):
    ctx = make_ctx("idle", NEUTRAL)
    ctx.sm.fire(Event.MOVE)
    ctx.sm.fire(Event.MOVE_SETTLED)
    path, law, tau = path_and_law(ctx, NEUTRAL, NEUTRAL)
    ctx.sm.fire(Event.STREAM_START)
    return ctx, StreamController(ctx, path, law, tau, source, 0)


def test_targets_from_the_bound_source_are_followed_and_others_refused():
    ctx, stream = streaming()
    target = NEUTRAL + np.array([1.0, 0, 0, 0, 0, 0])
    assert stream.target(target, "udp:127.0.0.1:5000", 1) == {"followed": True, "reason": None}
    with pytest.raises(StateError, match="udp:127.0.0.1:5000 is active"):
        stream.target(target, "udp:127.0.0.1:5001", 1)
    bad = stream.target(np.array([0, 0, 0, 0, 0, np.nan]), "udp:127.0.0.1:5000", 2)
    assert bad["followed"] is False and "finite" in bad["reason"]
    status = stream.status()
    assert status["kind"] == "stream" and status["stream"]["received"] == 2
    assert status["stream"]["dropped"] == 2 and status["stream"]["source"] == "udp:127.0.0.1:5000"
    assert stream.accept(None) == "udp:127.0.0.1:5000" and stream.status()["stream"]["source"] is None


def test_a_target_outside_the_envelope_is_counted_as_limited_and_not_followed():
    ctx, stream = streaming("udp:127.0.0.1:5000")
    far = NEUTRAL + np.array([0, 0, 200.0, 0, 0, 0])
    result = stream.target(far, "udp:127.0.0.1:5000", 1)
    assert result["followed"] is False and result["reason"]
    assert stream.status()["stream"]["limited"] == 1
    assert np.allclose(stream.path.target, NEUTRAL)


def test_a_lost_stream_holds_then_parks_with_the_park_controller():
    ctx, stream = streaming()
    follower = Follower(NEUTRAL)
    hold_cycles = int(CFG.motion.stream_timeout_ms / 1000 / DT) + 2
    for _ in range(hold_cycles):
        cmd, _ = follower.step(stream)
        assert cmd.successor is None
    assert stream.status()["stream"]["held"] is True and ctx.sm.state == "streaming"
    for _ in range(int(CFG.motion.stream_park_s / DT) + 2):
        cmd, _ = follower.step(stream)
        if cmd.successor is not None:
            break
    assert isinstance(cmd.successor, ParkController) and ctx.sm.state == "parking"
    assert cmd.successor.status()["label"] == "to the park pose (stream lost)"
    assert any("stream lost" in text for _, text in ctx.notes)
