"""The target-state estimator of a stream (control_core.planning.stream_follower) and the
generator's stop: velocity and acceleration from the last targets at 30/60/100 Hz with ±5 ms
arrival jitter, extrapolation at most one period, states the generator accepts; a stop from full
speed that never reverses."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.config import load_config
from control_core.planning.generator import MotionGenerator, MotionLimits
from control_core.planning.stream_follower import TargetEstimator, bounded_state

CFG = load_config()
LIMITS = MotionLimits.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
V0 = np.array([3.0, -2.0, 5.0, 0.05, -0.1, 0.02])     # cm/s, rad/s
A0 = np.array([4.0, 1.0, -6.0, 0.1, 0.0, -0.05])       # cm/s², rad/s²
Q0 = np.array([0.0, 0.0, 92.65, 0.0, 0.0, 0.0])


def pose_at(t):
    return Q0 + V0 * t + 0.5 * A0 * t * t


def jittered_stream(rate_hz, n, jitter_s=0.005, seed=0):
    """Arrival times at ``rate_hz`` with uniform jitter ±``jitter_s`` (kept in order), poses sampled there."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz + rng.uniform(-jitter_s, jitter_s, n)
    return np.maximum.accumulate(t)


@pytest.mark.parametrize("rate_hz", [30.0, 60.0, 100.0])
def test_velocity_and_acceleration_of_a_parabola_at_any_rate(rate_hz):
    est = TargetEstimator()
    for k in range(12):
        est.add(k / rate_hz, pose_at(k / rate_hz))
    state = est.state(est.last_time)
    assert state.extrapolated_s == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(state.position, pose_at(est.last_time), atol=1e-9)
    assert np.allclose(state.velocity, V0 + A0 * est.last_time, atol=1e-6)
    assert np.allclose(state.acceleration, A0, atol=1e-6)


@pytest.mark.parametrize("rate_hz", [30.0, 60.0, 100.0])
def test_a_parabola_sampled_on_the_senders_clock_and_arriving_with_jitter(rate_hz):
    """The sender samples at its steady rate; the arrivals carry ±5 ms of jitter: on the sender's
    clock fitted to the arrivals (at the least delayed one), the state is that of the parabola at the fitted time (its
    acceleration within a few % of the limit), where the arrival times alone would make the
    acceleration noise of the order of the limit itself."""
    arrivals = jittered_stream(rate_hz, 40, seed=5)
    est = TargetEstimator()
    for k, t in enumerate(arrivals):
        est.add(t, pose_at(k / rate_hz))
    state = est.state(est.last_time)
    offset = np.min(arrivals - np.arange(40) / rate_hz)        # the least delay: the clock is the arrivals'
    sender_t = state.t - offset
    assert np.allclose(state.position, pose_at(sender_t), atol=0.003 * np.abs(V0).max())
    assert np.allclose(state.velocity, V0 + A0 * sender_t, atol=0.05 * np.abs(V0).max())
    assert np.all(np.abs(state.acceleration - A0) <= 0.05 * LIMITS.acceleration)
    raw = TargetEstimator(window=5)
    raw._clock = raw._clock.__class__(maxlen=1)                 # the arrival times alone, for comparison
    for k, t in enumerate(arrivals):
        raw.add(t, pose_at(k / rate_hz))
    assert np.max(np.abs(raw.state(raw.last_time).acceleration - A0) / LIMITS.acceleration) > 0.1


def test_a_burst_after_a_stalled_receiver_keeps_the_senders_clock():
    """60 Hz sent steadily; the receiver stalls for most of a period and then reads the two
    datagrams it has within half a millisecond (as a loaded host does): their times stay on the
    sender's clock, so the velocity is that of the stream, where the arrival times would put it
    off by a third or more."""
    sent = np.arange(40) / 60.0
    arrivals = sent.copy()
    arrivals[31:33] = sent[32] + np.array([0.0, 0.0005])           # 31 late, read with 32
    est = TargetEstimator()
    for t_sent, t in zip(sent[:33], arrivals[:33]):
        est.add(t, pose_at(t_sent))
    state = est.state(est.last_time)
    assert np.allclose(state.velocity, V0 + A0 * sent[32], atol=0.02 * np.abs(V0).max())
    raw = TargetEstimator(window=5)
    raw._clock = raw._clock.__class__(maxlen=1)                 # the arrival times alone, for comparison
    for t_sent, t in zip(sent[:33], arrivals[:33]):
        raw.add(t, pose_at(t_sent))
    assert np.max(np.abs(raw.state(raw.last_time).velocity - (V0 + A0 * sent[32])) / np.abs(V0).max()) > 0.3


def test_a_sender_that_changes_its_rate_falls_back_to_the_arrival_times():
    est = TargetEstimator()
    times = list(np.arange(20) / 100.0) + list(0.19 + np.arange(1, 6) / 20.0)   # 100 Hz, then 20 Hz
    for t in times:
        est.add(t, pose_at(t))
    state = est.state(est.last_time)
    assert np.allclose(state.position, pose_at(times[-1]), atol=1e-6)
    assert np.allclose(state.velocity, V0 + A0 * times[-1], atol=1e-3)


@pytest.mark.parametrize("rate_hz", [30.0, 60.0, 100.0])
def test_a_line_through_nominal_poses_that_arrive_with_jitter_stays_near_the_velocity(rate_hz):
    """The sender samples on its own clock; the network adds ±5 ms: the fit over the arrival
    times keeps the velocity within the jitter's share of it (the window spans 4 periods)."""
    est = TargetEstimator(window=5, parabola_from=99)
    arrivals = jittered_stream(rate_hz, 30, seed=3)
    errors = []
    for k, t in enumerate(arrivals):
        est.add(t, Q0 + V0 * (k / rate_hz))
        if len(est) == 5:
            errors.append(np.max(np.abs(est.state(t).velocity - V0) / np.abs(V0)))
    # ±5 ms over a window of 4 periods: the relative error is bounded by about 2·5 ms / (4 periods).
    assert max(errors) < 2 * 0.005 / (4 / rate_hz) + 0.05


def test_extrapolation_is_at_most_one_period_past_the_newest_target():
    est = TargetEstimator()
    for k in range(5):
        est.add(k / 60.0, Q0 + V0 * (k / 60.0))
    last = est.last_time
    near = est.state(last + 0.005)
    assert near.extrapolated_s == pytest.approx(0.005)
    assert np.allclose(near.position, Q0 + V0 * (last + 0.005), atol=1e-9)
    late = est.state(last + 1.0)                 # a datagram long overdue
    assert late.extrapolated_s == pytest.approx(1 / 60.0)
    assert np.allclose(late.position, Q0 + V0 * (last + 1 / 60.0), atol=1e-9)
    assert est.state(last - 1.0).extrapolated_s == 0.0


def test_one_target_is_a_target_at_rest_and_a_repeated_stamp_replaces_the_newest():
    est = TargetEstimator()
    assert est.state(0.0) is None and est.period() is None
    est.add(1.0, Q0)
    state = est.state(2.0)
    assert np.allclose(state.position, Q0) and not state.velocity.any() and state.extrapolated_s == 0.0
    est.add(1.0, Q0 + 1.0)
    assert len(est) == 1 and np.allclose(est.state(1.0).position, Q0 + 1.0)
    est.clear()
    assert len(est) == 0
    with pytest.raises(ValueError, match="window"):
        TargetEstimator(window=1)


@pytest.mark.parametrize("v, a", [(1.0, 1.0), (0.99, 0.99), (0.5, -1.0), (-1.2, 3.0), (0.0, -2.0)])
def test_bounded_states_are_within_the_limits_and_the_generator_takes_them(v, a):
    vel, acc = bounded_state(v * LIMITS.velocity, a * LIMITS.acceleration, LIMITS.velocity, LIMITS.acceleration,
                             LIMITS.jerk)
    assert np.all(np.abs(vel) <= LIMITS.velocity) and np.all(np.abs(acc) <= LIMITS.acceleration)
    assert np.all(np.abs(vel) + acc ** 2 / (2 * LIMITS.jerk) <= LIMITS.velocity * (1 + 1e-12))
    gen = MotionGenerator(LIMITS, DT)
    gen.reset(Q0)
    gen.set_target_state(Q0 + np.array([5.0, 5.0, 5.0, 0.1, 0.1, 0.1]), vel, acc)
    for _ in range(10):
        step = gen.step()
        assert np.all(np.abs(step.velocity) <= LIMITS.velocity + 1e-9)


def test_a_stop_from_full_speed_never_reverses_and_ends_at_rest():
    gen = MotionGenerator(LIMITS, DT)
    gen.reset(Q0)
    far = Q0 + np.array([50.0, -50.0, 50.0, 1.0, -1.0, 1.0])
    gen.set_target(far)
    for _ in range(int(2.0 / DT)):            # at full speed in every DOF
        gen.step()
    assert np.all(np.abs(gen.velocity) >= 0.7 * LIMITS.velocity) and np.allclose(np.abs(gen.velocity[:3]), 10.0)
    start, direction = gen.pose, np.sign(gen.velocity)
    planned = gen.stop_path()
    gen.stop()
    poses = [start]
    for _ in range(int(3.0 / DT)):
        step = gen.step()
        poses.append(step.pose)
        if step.finished:
            break
    poses = np.array(poses)
    assert step.finished and np.allclose(gen.velocity, 0.0)
    assert np.all(np.diff(poses, axis=0) * direction >= -1e-12), "a DOF reversed while stopping"
    assert np.allclose(planned[-1], poses[-1])
    assert np.allclose(gen.target, poses[-1])            # at rest: held where it stopped
    gen.step()
    assert np.allclose(gen.pose, poses[-1])


def test_a_stop_comes_to_rest_exactly_and_the_next_target_is_planned_from_there():
    """Regression: a stop ended at rest with a rounding residue of 1e-16 cm/s made ruckig's time
    synchronisation fail on the next target (the console halted with a generation error)."""
    cfg = load_config()
    gen = MotionGenerator(MotionLimits.from_config(cfg), 1.0 / cfg.control.rate_hz)
    start = np.array([1.1, 0.98, 93.8, 0.0177, 0.0214, 0.0096])
    gen.reset(start)
    gen.set_target(start + np.array([3.0, -2.0, 2.5, 0.02, -0.03, 0.01]))
    for _ in range(40):
        gen.step()
    gen.stop()
    for _ in range(2000):
        if gen.step().finished and not gen.stopping:
            break
    assert not gen.stopping and np.all(gen.velocity == 0.0)
    rest = gen.pose
    gen.set_target(rest)
    assert gen.step().finished
    # A residue left in the state by rounding is cleared, not a generation failure.
    gen._inp.current_velocity = [0.0, 4.4e-16, 0.0, 0.0, 2.2e-16, 0.0]
    gen.set_target(rest + np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0]))
    for _ in range(300):
        step = gen.step()
    np.testing.assert_allclose(step.pose, rest + np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0]), atol=1e-9)
