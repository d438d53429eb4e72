"""The online motion generator (ruckig) and the on-line envelope (control_core/planning/generator.py).

Sources: the limits are the configuration's ([motion]); finite differences of the generated
reference must respect them (velocity, acceleration, jerk per DOF); the envelope uses the
definitions of the off-line check (docs/SPEC.md sections 7-9: link range, cond(D) of (33), load margins
(43)/(44), valve speed)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.config import ConfigError, config_from_dict, load_config
from control_core.model.kinematics import Geometry, inverse_kinematics
from control_core.planning.generator import Envelope, MotionError, MotionGenerator, MotionLimits
from control_core.model.statics import Payload, PointMass, StaticsModel

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
D2R = math.pi / 180


def deg_pose(x, y, z, a, b, g) -> np.ndarray:
    return np.array([x, y, z, a * D2R, b * D2R, g * D2R])


def run_to_target(gen: MotionGenerator, target: np.ndarray, max_s: float = 60.0) -> np.ndarray:
    gen.set_target(target)
    out = [gen.pose]
    for _ in range(int(max_s / gen.dt)):
        step = gen.step()
        out.append(step.pose)
        if step.finished:
            break
    else:
        pytest.fail("the generator did not reach its target")
    return np.array(out)


def assert_within_limits(poses: np.ndarray, limits: MotionLimits, dt: float, slack: float = 1.02) -> None:
    v = np.diff(poses, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    assert np.all(np.abs(v) <= limits.velocity * slack + 1e-9)
    assert np.all(np.abs(a) <= limits.acceleration * slack + 1e-6)
    # Jerk by finite differences of a sampled profile: a jerk switch inside a period shows as
    # the mean over that period, never above the limit.
    assert np.all(np.abs(j) <= limits.jerk * slack + 1e-3)


def test_park_from_neutral_reaches_the_park_pose_within_limits():
    limits = MotionLimits.from_config(CFG)
    gen = MotionGenerator(limits, DT)
    start = deg_pose(*CFG.motion.neutral_pose)
    park = deg_pose(*CFG.motion.park_pose)
    gen.reset(start)
    poses = run_to_target(gen, park)
    np.testing.assert_allclose(poses[-1], park, atol=1e-9)
    assert_within_limits(poses, limits, DT)
    # The z travel of 27.65 cm at 10 cm/s cannot take less than 2.765 s.
    assert len(poses) * DT >= (start[2] - park[2]) / limits.velocity[2]


def test_tilted_start_all_dofs_synchronised_and_within_limits():
    limits = MotionLimits.from_config(CFG)
    gen = MotionGenerator(limits, DT)
    gen.reset(deg_pose(3, -2, 85, 5, -4, 6))
    poses = run_to_target(gen, deg_pose(*CFG.motion.park_pose))
    assert_within_limits(poses, limits, DT)
    np.testing.assert_allclose(poses[-1], deg_pose(*CFG.motion.park_pose), atol=1e-9)


def test_speed_scale_slows_the_whole_profile():
    limits = MotionLimits.from_config(CFG)
    fast = MotionGenerator(limits, DT)
    slow = MotionGenerator(limits, DT)
    a, b = deg_pose(0, 0, 70, 0, 0, 0), deg_pose(0, 0, 100, 0, 0, 0)
    fast.reset(a)
    slow.reset(a)
    n_fast = len(run_to_target(fast, b))
    slow.set_target(b, limits.scaled(0.5))
    poses = run_to_target(slow, b)
    assert_within_limits(poses, limits.scaled(0.5), DT)
    assert len(poses) > 1.8 * n_fast  # time scales as 1/s for a profile limited everywhere


@pytest.mark.parametrize("s", [0.0, -0.5, 1.5, float("nan"), float("inf")])
def test_speed_scale_outside_0_1_is_refused(s):
    with pytest.raises(MotionError, match="speed_scale"):
        MotionLimits.from_config(CFG).scaled(s)


def test_retarget_mid_motion_stays_within_limits():
    """Streaming: the target jumps every few cycles; the reference never exceeds the limits."""
    limits = MotionLimits.from_config(CFG)
    gen = MotionGenerator(limits, DT)
    gen.reset(deg_pose(*CFG.motion.neutral_pose))
    rng = np.random.default_rng(3)
    poses = [gen.pose]
    for k in range(600):
        if k % 7 == 0:
            gen.set_target(deg_pose(*rng.uniform(-5, 5, 2), 92.65 + rng.uniform(-10, 10), *rng.uniform(-8, 8, 3)))
        poses.append(gen.step().pose)
    assert_within_limits(np.array(poses), limits, DT)


@pytest.mark.parametrize("bad", [[0, 0, float("nan"), 0, 0, 0], [0, 0, 80, 0, 0], [0, 0, float("inf"), 0, 0, 0]])
def test_non_finite_or_short_target_is_refused(bad):
    gen = MotionGenerator(MotionLimits.from_config(CFG), DT)
    before = gen.target
    with pytest.raises(MotionError, match="6 finite numbers"):
        gen.set_target(np.array(bad, dtype=float))
    np.testing.assert_array_equal(gen.target, before)


def test_non_positive_limits_are_refused():
    lim = MotionLimits.from_config(CFG)
    with pytest.raises(MotionError, match="jerk"):
        MotionGenerator(MotionLimits(lim.velocity, lim.acceleration, np.zeros(6)), DT)
    with pytest.raises(MotionError, match="dt"):
        MotionGenerator(lim, 0.0)


@pytest.mark.parametrize("field,value,match", [
    ("max_velocity", [1, 1, 1, 1, 1], "6 values"),
    ("max_jerk", [1, 1, 1, 1, 1, 0], "> 0"),
    ("stream_cond_limit", 5000.0, "below safety.cond_halt"),
    ("stream_park_s", 0.1, "longer than"),
])
def test_config_refuses_impossible_motion_settings(field, value, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict({"motion": {field: value}})


def _envelope(payload: Payload = Payload()) -> Envelope:
    return Envelope(CFG, GEOM, StaticsModel.build(CFG, GEOM, payload), DT)


def test_envelope_admits_the_neutral_pose_and_the_park_pose_with_the_tolerance():
    env = _envelope()
    verdict, lengths = env.check(deg_pose(*CFG.motion.neutral_pose))
    assert verdict.ok, verdict
    np.testing.assert_allclose(lengths, 99.68, atol=0.01)  # mid-stroke
    park = deg_pose(*CFG.motion.park_pose)
    assert not env.check(park)[0].ok  # 0.3 cm margin: park is at the retracted end
    assert env.check(park, length_margin=-CFG.links.length_tolerance_cm)[0].ok


def test_envelope_names_the_link_past_its_stroke():
    verdict, lengths = _envelope().check(deg_pose(0, 0, 123, 0, 0, 0))
    assert not verdict.ok and verdict.kind == "length" and verdict.unit == "cm"
    assert verdict.limit == pytest.approx(CFG.links.max_length_cm - CFG.motion.envelope_length_margin_cm)
    assert verdict.value == pytest.approx(lengths[verdict.link - 1])
    assert f"link {verdict.link}" in verdict.message


#: A straight line from the neutral pose towards a singular configuration inside the stroke
#: (cond(D) rises from 181 to ~4e5 at its end, every link between 81 and 124 cm on the way).
TOWARDS_SINGULAR = deg_pose(13.78, -19.0, 86.86, -14.67, -26.52, -26.96)


def test_envelope_refuses_high_cond_before_the_halt_threshold():
    """91.5 % of the way towards the singular pose: cond(D) between the streaming limit (800)
    and the halt threshold (1000), every link inside its stroke: refused by cond alone."""
    env = _envelope()
    neutral = deg_pose(*CFG.motion.neutral_pose)
    pose = neutral + 0.915 * (TOWARDS_SINGULAR - neutral)
    lengths = inverse_kinematics(GEOM, pose)
    assert np.all((lengths > CFG.links.min_length_cm + 0.3) & (lengths < CFG.links.max_length_cm - 0.3))
    verdict, _ = env.check(pose)
    assert not verdict.ok and verdict.kind == "cond"
    assert CFG.motion.stream_cond_limit < verdict.value < CFG.safety.cond_halt
    assert verdict.limit == CFG.motion.stream_cond_limit


def test_envelope_refuses_a_load_the_links_cannot_carry():
    heavy = Payload((PointMass(415.0, (40.0, 0.0, 0.0)),))  # links 1 and 6 near their push capacity
    verdict, _ = _envelope(heavy).check(deg_pose(*CFG.motion.neutral_pose))
    assert not verdict.ok and verdict.kind == "load_margin" and verdict.unit == "kgf"
    assert verdict.value <= CFG.motion.envelope_load_margin_kgf


def test_envelope_refuses_a_step_faster_than_the_valves():
    env = _envelope()
    a = deg_pose(*CFG.motion.neutral_pose)
    _, la = env.check(a)
    verdict, _ = env.check(deg_pose(0, 0, 92.65 + 2.0, 0, 0, 0), previous_lengths=la)  # 2 cm in 10 ms
    assert not verdict.ok and verdict.kind == "speed" and verdict.unit == "cm/s"
    ok, _ = env.check(deg_pose(0, 0, 92.65 + 0.05, 0, 0, 0), previous_lengths=la)  # 5 cm/s
    assert ok.ok


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-4, 4), min_size=6, max_size=6))
def test_generated_path_between_admissible_poses_stays_within_limits(offsets):
    limits = MotionLimits.from_config(CFG)
    gen = MotionGenerator(limits, DT)
    gen.reset(deg_pose(*CFG.motion.neutral_pose))
    target = deg_pose(*CFG.motion.neutral_pose) + np.array(offsets) * np.array([1, 1, 1, D2R, D2R, D2R])
    poses = run_to_target(gen, target)
    assert_within_limits(poses, limits, DT)
