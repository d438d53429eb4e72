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
    """A stream controller from holding at NEUTRAL, its clock the simulated time of the follower
    (the ideal plant) returned with it."""
    ctx = make_ctx("idle", NEUTRAL)
    ctx.sm.fire(Event.MOVE)
    ctx.sm.fire(Event.MOVE_SETTLED)
    path, law, tau = path_and_law(ctx, NEUTRAL, NEUTRAL)
    ctx.sm.fire(Event.STREAM_START)
    follower = Follower(NEUTRAL)
    return ctx, StreamController(ctx, path, law, tau, source, 0, clock=follower.now), follower


def test_targets_from_the_bound_source_are_followed_and_others_refused():
    ctx, stream, _ = streaming()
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
    ctx, stream, _ = streaming("udp:127.0.0.1:5000")
    far = NEUTRAL + np.array([0, 0, 200.0, 0, 0, 0])
    result = stream.target(far, "udp:127.0.0.1:5000", 1)
    assert result["followed"] is False and result["reason"]
    assert stream.status()["stream"]["limited"] == 1
    assert np.allclose(stream.path.target, NEUTRAL)


def test_a_lost_stream_holds_then_parks_with_the_park_controller():
    ctx, stream, follower = streaming()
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


def _stream_ramp(stream, follower, rate_hz, speed_cm_s, seconds, rng=None):
    """Targets along z at ``speed_cm_s`` from NEUTRAL, at ``rate_hz`` (optionally with jitter in the
    cycle a target arrives at), for ``seconds``; returns the reference poses of every cycle."""
    poses, next_t = [], 0.0
    for c in range(int(seconds / DT)):
        t = c * DT
        while next_t <= t:
            target = NEUTRAL + np.array([0, 0, speed_cm_s * next_t, 0, 0, 0])
            assert stream.target(target, "udp:127.0.0.1:5000", follower.cycle)["followed"]
            next_t += 1.0 / rate_hz
        cmd, _ = follower.step(stream)
        poses.append(cmd.pose_cmd.copy())
    return np.array(poses)


def test_a_stream_lost_at_full_speed_stops_without_reversal_beyond_the_loss_pose():
    ctx, stream, follower = streaming()
    full = CFG.motion.max_velocity[2]
    before = _stream_ramp(stream, follower, 60.0, full, 1.0)
    assert before[-1, 2] - before[-2, 2] > 0.5 * full * DT        # moving fast when the stream is lost
    after = []
    for _ in range(int(2.0 / DT)):
        cmd, _ = follower.step(stream)
        after.append(cmd.pose_cmd.copy())
    after = np.array(after)
    z = np.r_[before[-1, 2], after[:, 2]]
    assert np.all(np.diff(z) >= -1e-9), "z reversed after the loss"
    assert np.allclose(after[-1], after[-2]), "not at rest 2 s after the loss"
    for dof in range(6):      # every DOF monotonic until rest
        d = np.diff(np.r_[before[-1, dof], after[:, dof]])
        assert np.all(d >= -1e-9) or np.all(d <= 1e-9)
    assert stream.status()["stream"]["held"] is True
    assert any("stopping at the jerk limits" in text for _, text in ctx.notes)
    # It stops beyond where the stream was lost, within the stopping distance at the limits.
    v, a, j = full, CFG.motion.max_acceleration[2], CFG.motion.max_jerk[2]
    assert before[-1, 2] <= after[-1, 2] <= before[-1, 2] + v * (v / a + a / j)


def test_a_stream_resumes_after_a_stop():
    """A stream lost, held, then resumed at another pose (sent at 60 Hz, standing still): the
    pose is reached, with no overshoot past it and no reversal on the way down (beyond 10 µm)."""
    ctx, stream, follower = streaming()
    _stream_ramp(stream, follower, 60.0, 5.0, 0.5)
    for _ in range(int(0.5 / DT)):
        follower.step(stream)
    assert stream.status()["stream"]["held"] is True
    held = stream.path.pose.copy()
    back = NEUTRAL + np.array([0, 0, 1.0, 0, 0, 0])
    assert back[2] < held[2]
    poses, next_t = [], follower.now()
    for _ in range(int(3.0 / DT)):
        while next_t <= follower.now():
            assert stream.target(back, "udp:127.0.0.1:5000", follower.cycle)["followed"]
            next_t += 1 / 60
        assert stream.status()["stream"]["held"] is False
        cmd, _ = follower.step(stream)
        poses.append(cmd.pose_cmd[2])
    assert np.allclose(cmd.pose_cmd, back, atol=1e-6)
    top = int(np.argmax(poses))                 # the stop's own travel up, then down to it
    settle = 0.001                              # cm: what the catch-up leaves to the direct law
    assert min(poses) >= back[2] - settle and np.all(np.diff(poses[top:]) <= settle)


def test_the_latency_of_each_followed_target_is_reported():
    ctx, stream, follower = streaming()
    assert stream.status()["stream"]["latency_n"] == 0 and stream.status()["stream"]["latency_ms_p99"] is None
    for k in range(20):
        arrived = follower.now() - 0.004        # arrived 4 ms before the loop took it
        stream.target(NEUTRAL + np.array([0, 0, 0.01 * k, 0, 0, 0]), "udp:127.0.0.1:5000", follower.cycle, arrived)
        follower.step(stream)
        follower.step(stream)                   # a second cycle without a new target notes nothing
    s = stream.status()["stream"]
    assert s["latency_n"] == 20
    assert 4.0 <= s["latency_ms_p50"] <= s["latency_ms_p99"] < 4.0 + 50.0
    timing = ctx.timing.summary(DT)
    assert timing["latency_n"] == 20 and timing["latency_ms_p99"] == pytest.approx(s["latency_ms_p99"])


def test_a_stop_that_would_leave_the_envelope_is_held_at_the_last_admissible_pose():
    """A stream climbing at nearly full speed up to just below the top of the stroke, then lost:
    stopping at the jerk limits would go past the top; the envelope is named (the stopping path's
    note, or the cycle's warning) and no reference pose leaves it, none goes back."""
    ctx, stream, follower = streaming()
    margin = stream.path.path_margin
    lo, hi = 0.0, 60.0          # the highest z above NEUTRAL the on-line check admits, by bisection
    for _ in range(40):
        mid = (lo + hi) / 2
        ok = ctx.envelope.check(NEUTRAL + np.array([0, 0, mid, 0, 0, 0]), None, margin)[0].ok
        lo, hi = (mid, hi) if ok else (lo, mid)
    speed = 0.95 * CFG.motion.max_velocity[2]
    poses, warnings, next_t = [], [], 0.0

    def cycle():
        cmd, w = follower.step(stream)
        poses.append(cmd.pose_cmd.copy())
        warnings.extend(w)

    while speed * next_t < lo - 0.5:
        while next_t <= follower.now():
            target = NEUTRAL + np.array([0, 0, speed * next_t, 0, 0, 0])
            assert stream.target(target, "udp:127.0.0.1:5000", follower.cycle)["followed"]
            next_t += 1 / 60
        cycle()
    assert np.diff(np.array(poses)[-3:, 2]).min() > 0.9 * speed * DT        # at full speed when lost
    for _ in range(int(2.0 / DT)):
        cycle()
    poses = np.array(poses)
    assert stream.status()["stream"]["held"] is True
    # Named: the stop before the edge (following on would leave no room to stop), or the stopping
    # path's note, or the cycle's warning.
    assert any("leave no room to stop inside the envelope" in text or "would leave the envelope" in text
               for _, text in ctx.notes) or \
        any(text.startswith("envelope:") for text in warnings), (list(ctx.notes), warnings)
    for pose in poses:
        assert ctx.envelope.check(pose, None, margin)[0].ok
    assert np.all(np.diff(poses[:, 2]) >= -1e-9)       # held, never back
    assert np.allclose(poses[-1], poses[-2])


@pytest.mark.parametrize("arrived", [float("nan"), float("inf"), "now"])
def test_an_arrival_time_that_is_not_a_finite_number_is_refused_and_changes_nothing(arrived):
    ctx, stream, _ = streaming()
    with pytest.raises(ValueError, match="arrived"):
        stream.target(NEUTRAL + np.array([1.0, 0, 0, 0, 0, 0]), "udp:127.0.0.1:5000", 1, arrived)
    assert stream.status()["stream"]["received"] == 0 and np.allclose(stream.path.target, NEUTRAL)


@pytest.mark.parametrize("rate_hz", [30.0, 60.0, 100.0])
def test_a_jittered_stream_that_jumps_and_stops_is_followed_inside_the_envelope_without_overshoot(rate_hz):
    """Targets at 30/60/100 Hz, each arriving up to ±5 ms off its slot (stamped on arrival, as the
    UDP listener does; the loop takes it at the next cycle), a 2 cm jump in z, then nothing: every
    reference inside the envelope, the jump approached without passing it, the sine's extremes
    not passed once it is followed (after the start's catch-up), and after the loss no reversal
    until rest."""
    ctx, stream, follower = streaming()
    rng = np.random.default_rng(int(rate_hz))
    slots = np.arange(0.0, 2.0, 1.0 / rate_hz)
    arrivals = np.maximum.accumulate(slots + rng.uniform(-0.005, 0.005, slots.size))
    def sent(t):
        return NEUTRAL + np.array([1.5 * np.sin(2 * np.pi * 0.4 * t), 0, 2.0 * (t >= 1.0), 0, 0, 0])
    poses, k, held_at = [], 0, None
    for c in range(int(3.5 / DT)):
        while k < slots.size and arrivals[k] <= c * DT:
            assert stream.target(sent(slots[k]), "udp:127.0.0.1:5000", follower.cycle, arrivals[k])["followed"]
            k += 1
        cmd, _ = follower.step(stream)
        poses.append(cmd.pose_cmd.copy())
        if held_at is None and stream.status()["stream"]["held"]:
            held_at = c * DT
    # Held once no target came for motion.stream_timeout_ms (200 ms), within the cycle after.
    assert held_at is not None and held_at <= arrivals[-1] + CFG.motion.stream_timeout_ms / 1000 + 2 * DT
    assert held_at >= arrivals[-1] + CFG.motion.stream_timeout_ms / 1000 - DT
    poses = np.array(poses)
    for pose in poses:
        assert ctx.envelope.check(pose, None, stream.path.path_margin)[0].ok
    z = poses[:, 2] - NEUTRAL[2]
    assert z.max() <= 2.0 + 1e-9 and z.min() >= -1e-9            # the jump never overshot
    x = poses[int(1.0 / DT):, 0]
    assert np.abs(x).max() <= 1.5 + 0.02                          # nor the sine's extremes, once followed
    lost = int(2.0 / DT) + int(CFG.motion.stream_timeout_ms / 1000 / DT) + 1
    for dof in range(6):
        d = np.diff(poses[lost:, dof])
        assert np.all(d >= -1e-9) or np.all(d <= 1e-9), f"DOF {dof} reversed after the loss"
    assert stream.status()["stream"]["held"] is True


def test_a_stream_that_stops_at_the_envelopes_edge_is_followed_without_passing_it():
    """The envelope rule (a stream is followed directly only while a stop from the reference's
    state would come to rest inside the envelope): a stream climbing at 0.95 of the velocity limit
    that stops at the highest z the envelope admits, and goes on sending that pose. No reference
    leaves the envelope, none passes the edge, none goes back, and it comes to rest there."""
    ctx, stream, follower = streaming()
    margin = stream.path.path_margin
    lo, hi = 0.0, 60.0          # the highest z above NEUTRAL a target is admitted at, by bisection
    for _ in range(40):
        mid = (lo + hi) / 2
        ok = stream.path.admissible(NEUTRAL + np.array([0, 0, mid, 0, 0, 0])).ok
        lo, hi = (mid, hi) if ok else (lo, mid)
    speed = 0.95 * CFG.motion.max_velocity[2]
    poses, next_t = [], 0.0
    for _ in range(int((lo / speed + 3.0) / DT)):
        while next_t <= follower.now():
            target = NEUTRAL + np.array([0, 0, min(lo, speed * next_t), 0, 0, 0])
            assert stream.target(target, "udp:127.0.0.1:5000", follower.cycle)["followed"]
            next_t += 1 / 60
        cmd, _ = follower.step(stream)
        poses.append(cmd.pose_cmd.copy())
    poses = np.array(poses)
    for pose in poses:
        assert ctx.envelope.check(pose, None, margin)[0].ok
    z = poses[:, 2] - NEUTRAL[2]
    assert z.max() <= lo + 1e-9, "passed the envelope's edge"
    assert np.all(np.diff(z) >= -1e-9), "went back"
    assert np.allclose(poses[-1], poses[-2]) and stream.status()["stream"]["held"] is False
