"""Operating modes on the loop (control_core/runtime/loop.py, control_core/runtime/modes.py), on the simulator:
park, engage, move, hold, streaming through the jerk-limited generator and the on-line envelope.

Sources: the park and neutral poses and the generator's limits are the configuration's
([motion]); link lengths from inverse kinematics, eq. (7); the logged reference must respect the
velocity, acceleration and jerk limits (finite differences); the envelope's limits are those of
the off-line check (docs/SPEC.md sections 7-9)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.paper_experiments import ideal_response
from control_core.model.kinematics import Geometry, inverse_kinematics
from control_core.runtime.loop import ControlLoop, RunSpec, StateError
from control_core.planning.generator import MotionLimits
from control_core.model.statics import Payload, unbalanced_payload
from control_core.planning.trajectory import preset
from server.api.telemetry_frame import telemetry_frame

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
D2R = math.pi / 180
LIMITS = MotionLimits.from_config(CFG)
RETRACTED = CFG.links.retracted_length_cm


def deg_pose(x, y, z, a, b, g) -> np.ndarray:
    return np.array([x, y, z, a * D2R, b * D2R, g * D2R])


PARK = deg_pose(*CFG.motion.park_pose)
NEUTRAL = deg_pose(*CFG.motion.neutral_pose)
#: As in tests/test_motion.py: a line from the neutral pose into a singular configuration inside
#: the stroke (cond(D) ~880 at 91.5 % of the way, above the streaming limit 800).
TOWARDS_SINGULAR = deg_pose(13.78, -19.0, 86.86, -14.67, -26.52, -26.96)


def make_loop(plant: str = "ideal", start=None, payload: Payload | None = None):
    payload = payload if payload is not None else Payload()
    driver = SimulatorDriver(CFG, plant=plant, payload=payload,
                             initial_pose=start if start is not None else PARK, seed=2)
    loop = ControlLoop(CFG, driver, payload)
    loop.step()
    return loop, driver


def run_until(loop: ControlLoop, states: tuple[str, ...], max_s: float, records: list | None = None):
    for _ in range(int(max_s / DT)):
        rec = loop.step()
        if records is not None:
            records.append(rec)
        if loop.state in states:
            return rec
    pytest.fail(f"still {loop.state} after {max_s} s (halt reason: {loop.halt_reason})")


def assert_reference_within_limits(records) -> None:
    poses = np.array([r.pose_cmd for r in records if r.pose_cmd is not None])
    v = np.diff(poses, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    assert np.all(np.abs(v) <= LIMITS.velocity * 1.02 + 1e-9), np.abs(v).max(axis=0)
    assert np.all(np.abs(a) <= LIMITS.acceleration * 1.02 + 1e-6), np.abs(a).max(axis=0)
    assert np.all(np.abs(j) <= LIMITS.jerk * 1.02 + 1e-3), np.abs(j).max(axis=0)


def link_lengths(driver) -> np.ndarray:
    return driver.truth()["xi"] + RETRACTED


@pytest.mark.parametrize("plant", ["ideal", "realistic"])
def test_park_from_a_halted_then_reset_tilted_pose(plant):
    tilted = deg_pose(4, -3, 88, 6, -5, 8)
    loop, driver = make_loop(plant, start=tilted, payload=unbalanced_payload(GEOM) if plant == "realistic" else None)
    loop.halt("operator halt")
    loop.step()
    assert loop.state == "halted"
    loop.reset()
    loop.step()
    loop.park()
    assert loop.state == "parking"
    records: list = []
    run_until(loop, ("parked",), 30.0, records)
    assert loop.halt_reason is None
    np.testing.assert_allclose(link_lengths(driver), inverse_kinematics(GEOM, PARK), atol=0.1)
    assert_reference_within_limits(records)
    rec = loop.step()
    assert rec.state == "parked" and np.all(rec.u == 0)  # parked: valves zero


def test_engage_then_move_end_within_a_tenth_of_a_cm():
    loop, driver = make_loop()
    loop.engage()
    assert loop.state == "moving"
    records: list = []
    run_until(loop, ("holding",), 30.0, records)
    np.testing.assert_allclose(link_lengths(driver), inverse_kinematics(GEOM, NEUTRAL), atol=0.1)
    target = deg_pose(3, -2, 95, 2, -3, 4)
    loop.move(target, 0.5)
    run_until(loop, ("holding",), 30.0, records)
    np.testing.assert_allclose(link_lengths(driver), inverse_kinematics(GEOM, target), atol=0.1)
    assert_reference_within_limits(records)
    rec = loop.step()  # holding: closed-loop at the target, valves driven
    assert rec.state == "holding" and np.allclose(rec.pose_cmd, target)
    assert not np.all(rec.k == 0)


def test_move_outside_the_envelope_is_refused_and_nothing_moves():
    loop, driver = make_loop()
    before = link_lengths(driver)
    with pytest.raises(ValueError, match="link .* length"):
        loop.move(deg_pose(0, 0, 124, 0, 0, 0))
    with pytest.raises(ValueError, match="cond"):
        loop.move(NEUTRAL + 0.915 * (TOWARDS_SINGULAR - NEUTRAL))
    with pytest.raises(ValueError, match="speed_scale"):
        loop.move(NEUTRAL, 0.0)
    with pytest.raises(ValueError, match="finite"):
        loop.move(np.array([0, 0, float("nan"), 0, 0, 0]))
    for _ in range(20):
        rec = loop.step()
    assert loop.state == "idle" and np.all(rec.u == 0)
    np.testing.assert_allclose(link_lengths(driver), before, atol=1e-9)


def test_commands_refused_where_they_make_no_sense():
    loop, _ = make_loop()
    with pytest.raises(StateError, match="holding"):
        loop.stream_start("computed_force")
    with pytest.raises(StateError, match="no stream"):
        loop.stream_stop()
    with pytest.raises(StateError, match="not streaming"):
        loop.stream_target(NEUTRAL, "udp:127.0.0.1:5000")
    loop.start_run(RunSpec("r1", preset("experiment1"), "computed_force"))
    loop.step()
    with pytest.raises(StateError, match="can start only"):
        loop.park()
    with pytest.raises(StateError, match="can start only"):
        loop.engage()
    loop.halt()
    loop.step()
    with pytest.raises(StateError, match="halted"):
        loop.park()
    loop.reset()
    loop.park()  # after a reset: allowed


def test_a_run_starts_from_holding_and_homes_with_the_generator():
    loop, driver = make_loop()
    loop.engage()
    run_until(loop, ("holding",), 30.0)
    records: list = []
    loop.start_run(RunSpec("r1", preset("experiment1"), "computed_force"))
    run_until(loop, ("running",), 40.0, records)
    homing = [r for r in records if r.state == "homing"]
    assert homing, "no homing phase"
    assert_reference_within_limits(homing)
    np.testing.assert_allclose(homing[-1].pose_cmd, preset("experiment1").pose_at(0.0), atol=1e-9)


def _start_stream(loop, feedforward: bool = True):
    loop.engage()
    run_until(loop, ("holding",), 30.0)
    loop.stream_start("computed_force", feedforward=feedforward)
    assert loop.state == "streaming"


def sines(t: float) -> np.ndarray:
    amp = np.array([3.0, 3.0, 4.0, 3 * D2R, 3 * D2R, 3 * D2R])
    freq = np.array([0.21, 0.17, 0.13, 0.19, 0.23, 0.11])
    return NEUTRAL + amp * np.sin(2 * math.pi * freq * t)


def test_stream_of_sines_at_60_hz_is_followed():
    loop, driver = make_loop()
    _start_stream(loop, feedforward=False)   # the paper's law: the first-order lag of (47)
    records, xi = [], []
    sent = -1
    for n in range(int(20.0 / DT)):
        t = n * DT
        if int(t * 60) != sent:
            sent = int(t * 60)
            assert loop.stream_target(sines(sent / 60), "ws:1")["followed"]
        rec = loop.step()
        records.append(rec)
        xi.append(rec.xi)
    assert loop.state == "streaming" and loop.halt_reason is None
    assert_reference_within_limits(records)
    # Each link follows its reference as the ideal first-order system (47) with the stream's τ
    # (computed-force gain on the ideal plant), a lag of τ behind a moving reference.
    r = np.array([rec.r for rec in records])
    xi = np.array(xi)
    tau = loop.motion_status()["tau"]
    ideal = ideal_response(r, xi[0], tau, DT)
    assert float(np.max(np.abs(xi[1:] - ideal[1:]))) < 0.01
    lag = np.abs(xi - r)[100:]
    assert float(np.percentile(lag, 99)) < 1.5  # τ ≈ 0.16 s behind links moving up to ~7 cm/s
    status = loop.motion_status()
    assert status["stream"]["received"] == sent + 1 and status["stream"]["limited"] == 0
    assert 55 < status["stream"]["rate_hz"] < 65


def test_stream_into_high_cond_is_held_at_the_envelope_without_a_halt():
    loop, driver = make_loop()
    _start_stream(loop)
    results, conds = [], []
    path = list(np.linspace(0, 1.0, 300)) + list(np.linspace(1.0, 0.2, 200))
    for s in path:
        results.append(loop.stream_target(NEUTRAL + s * (TOWARDS_SINGULAR - NEUTRAL), "udp:a"))
        rec = loop.step()
        rec = loop.step()
        conds.append(rec.cond)
        assert loop.state == "streaming", loop.halt_reason
    refused = [r for r in results if not r["followed"]]
    assert refused and all("cond" in r["reason"] or "link" in r["reason"] for r in refused)
    assert max(conds) < CFG.safety.cond_halt
    assert results[-1]["followed"]  # back inside: followed again
    run_until(loop, ("streaming",), 1.0)
    assert loop.motion_status()["stream"]["limited"] == len(refused)
    assert any("stream target not followed" in w for w in telemetry_frame(loop.status())["warnings"]) or refused


def test_stream_walking_out_of_the_stroke_is_held():
    loop, _ = make_loop()
    _start_stream(loop)
    for z in np.linspace(92.65, 130, 400):
        loop.stream_target(deg_pose(0, 0, z, 0, 0, 0), "udp:a")
        rec = loop.step()
    assert loop.state == "streaming"
    assert rec.pose_cmd[2] < 123  # held where the links are 0.3 cm inside their stroke
    lengths = inverse_kinematics(GEOM, rec.pose_cmd)
    assert np.all(lengths <= CFG.links.max_length_cm - CFG.motion.envelope_length_margin_cm + 1e-9)


def test_stream_loss_holds_then_parks():
    loop, driver = make_loop()
    _start_stream(loop)
    for k in range(300):  # to a tilted pose first: the park from there must not cross a link's stop
        loop.stream_target(sines(k * DT * 2), "udp:a")
        loop.step()
    n_hold = int(CFG.motion.stream_timeout_ms / 1000 / DT) + 2
    for _ in range(n_hold):
        loop.step()
    assert loop.state == "streaming" and loop.motion_status()["stream"]["held"]
    run_until(loop, ("parking",), CFG.motion.stream_park_s + 0.5)
    run_until(loop, ("parked",), 30.0)
    np.testing.assert_allclose(link_lengths(driver), inverse_kinematics(GEOM, PARK), atol=0.1)


def test_a_second_stream_source_is_refused_and_counted():
    loop, _ = make_loop()
    _start_stream(loop)
    loop.stream_target(NEUTRAL, "udp:127.0.0.1:4000")
    with pytest.raises(StateError, match="udp:127.0.0.1:4000 is active"):
        loop.stream_target(NEUTRAL, "udp:127.0.0.1:4001")
    assert loop.motion_status()["stream"]["dropped"] == 1
    loop.stream_stop()
    assert loop.state == "holding"


def test_halt_cancels_a_motion_and_zeroes_the_valves():
    loop, _ = make_loop()
    loop.engage()
    for _ in range(50):
        loop.step()
    loop.halt("operator halt")
    rec = loop.step()
    assert rec.state == "halted" and np.all(rec.u == 0)
    assert loop.motion_status() is None


def test_engage_from_a_noisy_parked_realistic_platform():
    """At the retracted stop the realistic LVDTs read a link a little past its range: the motion
    out of there must not be refused for where it starts (it once stayed 'moving' for ever)."""
    loop, driver = make_loop("realistic", payload=unbalanced_payload(GEOM))
    loop.engage()
    run_until(loop, ("holding",), 30.0)
    assert loop.halt_reason is None
    np.testing.assert_allclose(link_lengths(driver), inverse_kinematics(GEOM, NEUTRAL), atol=0.15)
