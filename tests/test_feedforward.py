"""Feedforward of the reference's link speeds (docs/SPEC.md section 21): u = k·(e + τ·ṙ) with the
computed-force gain of (46), ṙ from the run's table (central differences of r_i at the control
period) or from the generator's pose velocity through the link Jacobian (park, engage, move,
stream); the off-line check's valve demand |k·τ·ṙ| against u_max.

Sources: docs/SPEC.md sections 10 and 21; Experiment 1 (section 11) on the ideal plant, where
without feedforward the computed-force law lags by τ·ṙ (≈ 0.9 cm)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.config import load_config
from control_core.control.gains import computed_force_gain, feedforward_voltage
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.kinematics import Geometry, inverse_kinematics, inverse_kinematics_batch, length_jacobian
from control_core.model.statics import Payload, StaticsModel, static_forces, unbalanced_payload
from control_core.planning.reference import TrajectoryReference, link_rates
from control_core.planning.trajectory import parse_document, preset
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.safety.offline import check_trajectory, feedforward_demand

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
D2R = math.pi / 180
RETRACTED = CFG.links.retracted_length_cm
PARK = np.array([*CFG.motion.park_pose[:3], *(v * D2R for v in CFG.motion.park_pose[3:])])
NEUTRAL = np.array([*CFG.motion.neutral_pose[:3], *(v * D2R for v in CFG.motion.neutral_pose[3:])])


def experiment1_run(controller: str, feedforward: bool) -> tuple[dict, list]:
    geom_payload = unbalanced_payload(GEOM)
    traj = preset("experiment1")
    records: list = []
    loop = ControlLoop(CFG, SimulatorDriver(CFG, plant="ideal", payload=geom_payload, initial_pose=traj.pose_at(0.0)),
                       geom_payload, record_sink=records.append)
    loop.step()
    loop.start_run(RunSpec("ff", traj, controller, feedforward=feedforward))
    for _ in range(int(120.0 / DT)):
        loop.step()
        if loop.state in ("done", "halted"):
            break
    assert loop.state == "done", loop.halt_reason
    return loop.run_metrics("ff"), records


@pytest.mark.parametrize("controller", ["computed_force", "constant"])
def test_experiment1_with_feedforward_tracks_within_half_a_millimetre(controller):
    metrics, records = experiment1_run(controller, True)
    assert metrics["max_link_error_cm"] <= 0.05
    assert metrics["saturated_cycles"] == 0
    running = [r for r in records if r.state == "running"]
    assert float(np.max([np.max(np.abs(r.r - r.xi)) for r in running])) <= 0.05


def test_experiment1_without_feedforward_keeps_the_papers_lag():
    metrics, _ = experiment1_run("computed_force", False)
    assert metrics["max_link_error_cm"] > 0.5   # τ·ṙ: the paper's law, unchanged


def test_the_computed_force_law_with_feedforward_is_k_of_e_plus_tau_rdot():
    """In the running phase u = k·(e + τ·ṙ), k of (46) for the direction of e + τ·ṙ, ṙ the table's."""
    metrics, records = experiment1_run("computed_force", True)
    tau = metrics["tau"]
    traj = preset("experiment1")
    times, poses = traj.sampled(DT)
    rdot = link_rates(inverse_kinematics_batch(GEOM, poses) - RETRACTED, times)
    running = [r for r in records if r.state == "running"][5:400]
    for rec in running:
        n = int(round(rec.t / DT))
        e_ff = rec.r - rec.xi + tau * rdot[n]
        k = computed_force_gain(tau, rec.f, e_ff, CFG.actuator)
        np.testing.assert_allclose(rec.u, k * e_ff, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(rec.k, k, rtol=1e-12)


def test_the_reference_table_of_link_speeds_is_central_differences():
    traj = preset("experiment1")
    ref = TrajectoryReference(traj, GEOM, RETRACTED, DT, rates=True)
    for n in (1, 57, 400):
        _, r_prev = ref.at(n - 1)
        _, r_next = ref.at(n + 1)
        np.testing.assert_allclose(ref.rate(n), (r_next - r_prev) / (2 * DT), rtol=1e-9, atol=1e-12)
    assert np.all(ref.rate(ref.r.shape[0] + 10) == 0.0)   # held at the end: at rest
    # Evaluated cycle by cycle (a trajectory too long to tabulate): the same numbers.
    untab = TrajectoryReference(traj, GEOM, RETRACTED, DT, max_periods=1, rates=True)
    assert not untab.tabulated
    for n in (1, 57, 400):
        np.testing.assert_allclose(untab.rate(n), ref.rate(n), rtol=1e-9, atol=1e-9)
    # Without feedforward no table of speeds is made (the paper's runs are as before).
    assert TrajectoryReference(traj, GEOM, RETRACTED, DT).rdot is None


def test_the_valve_voltage_of_the_feedforward_is_k_tau_rdot_for_any_tau():
    f = np.array([-60.0, -55.0, -50.0, -58.0, -52.0, -57.0])
    rdot = np.array([5.0, -3.0, 0.0, 12.0, -0.5, 1.0])
    for tau in (0.05, 0.16, 0.4):
        np.testing.assert_allclose(feedforward_voltage(f, rdot, CFG.actuator),
                                   computed_force_gain(tau, f, rdot, CFG.actuator) * tau * rdot, rtol=1e-12)


def make_loop(start: np.ndarray):
    driver = SimulatorDriver(CFG, plant="ideal", payload=Payload(), initial_pose=start, seed=2)
    records: list = []
    loop = ControlLoop(CFG, driver, Payload(), record_sink=records.append)
    loop.step()
    return loop, driver, records


def run_until(loop, states, max_s):
    for _ in range(int(max_s / DT)):
        loop.step()
        if loop.state in states:
            return
    pytest.fail(f"still {loop.state} after {max_s} s (halt reason: {loop.halt_reason})")


def lengths(driver) -> np.ndarray:
    return driver.truth()["xi"] + RETRACTED


def test_engage_move_and_park_with_feedforward_end_at_the_target_and_lag_less():
    loop, driver, records = make_loop(PARK)
    loop.engage()
    assert loop.motion_status()["feedforward"] is True
    run_until(loop, ("holding",), 30.0)
    np.testing.assert_allclose(lengths(driver), inverse_kinematics(GEOM, NEUTRAL), atol=0.1)
    target = NEUTRAL + np.array([3.0, -2.0, 5.0, 2 * D2R, -3 * D2R, 4 * D2R])
    start = len(records)
    loop.move(target, 0.5)
    run_until(loop, ("holding",), 30.0)
    np.testing.assert_allclose(lengths(driver), inverse_kinematics(GEOM, target), atol=0.1)
    lag_ff = max(float(np.max(np.abs(r.r - r.xi))) for r in records[start:])
    loop.park(feedforward=True)
    run_until(loop, ("parked",), 40.0)
    np.testing.assert_allclose(lengths(driver), inverse_kinematics(GEOM, PARK), atol=0.1)

    # The same move without feedforward lags by τ·ṙ.
    loop2, driver2, records2 = make_loop(NEUTRAL)
    loop2.move(NEUTRAL, 1.0, feedforward=False)
    run_until(loop2, ("holding",), 30.0)
    assert loop2.motion_status()["feedforward"] is False
    start = len(records2)
    loop2.move(target, 0.5, feedforward=False)
    run_until(loop2, ("holding",), 30.0)
    lag_paper = max(float(np.max(np.abs(r.r - r.xi))) for r in records2[start:])
    assert lag_ff < 0.2 * lag_paper


def test_the_generator_velocity_through_the_link_jacobian_is_the_link_speed():
    """ṙ = J(q)·q̇ of a move: the valves are k·(e + τ·ṙ) with that ṙ."""
    loop, driver, records = make_loop(NEUTRAL)
    loop.move(NEUTRAL, 1.0)
    run_until(loop, ("holding",), 30.0)
    target = NEUTRAL + np.array([4.0, 0.0, 6.0, 0.0, 0.0, 0.0])
    loop.move(target, 0.5)
    tau = loop.motion_status()["tau"]
    start = len(records)
    for _ in range(80):
        loop.step()
    moving = records[start + 1:]
    for prev, rec in zip(moving, moving[1:]):
        # The generator's velocity is that of its path: the backward difference of its poses.
        qdot = (rec.pose_cmd - prev.pose_cmd) / DT
        rdot = length_jacobian(GEOM, rec.pose_cmd) @ qdot
        e_ff = rec.r - rec.xi + tau * rdot
        k = computed_force_gain(tau, rec.f, e_ff, CFG.actuator)
        np.testing.assert_allclose(rec.u, k * e_ff, atol=0.05)


@pytest.mark.parametrize("bad", [1, "yes", None])
def test_a_feedforward_that_is_not_a_bool_is_refused_and_nothing_changes(bad):
    loop, driver, records = make_loop(NEUTRAL)
    with pytest.raises(ValueError, match="feedforward must be true or false"):
        loop.move(NEUTRAL, 1.0, feedforward=bad)
    assert loop.state == "idle"
    with pytest.raises(ValueError, match="feedforward must be true or false"):
        loop.start_run(RunSpec("x", preset("experiment1"), "computed_force", feedforward=bad))
    assert loop.state == "idle"


def fast_line(seconds: float) -> object:
    """Up 20 cm and back in ``seconds`` (a straight line in z from the neutral pose)."""
    z0 = CFG.motion.neutral_pose[2]
    samples = [{"t": 0.0, "x": 0, "y": 0, "z": z0, "alpha": 0, "beta": 0, "gamma": 0},
               {"t": seconds / 2, "x": 0, "y": 0, "z": z0 + 20, "alpha": 0, "beta": 0, "gamma": 0},
               {"t": seconds, "x": 0, "y": 0, "z": z0, "alpha": 0, "beta": 0, "gamma": 0}]
    return parse_document({"name": "line", "samples": samples})


def test_the_offline_check_reports_the_valve_demand_of_a_feedforward_run():
    slow = fast_line(20.0)
    assert check_trajectory(CFG, GEOM, slow, Payload(), dt=DT, feedforward=True).ok
    fast = fast_line(1.0)
    plain = check_trajectory(CFG, GEOM, fast, Payload(), dt=DT)
    assert not any(v["kind"] == "valve" for v in plain.violations)
    report = check_trajectory(CFG, GEOM, fast, Payload(), dt=DT, feedforward=True)
    valve = [v for v in report.violations if v["kind"] == "valve"]
    assert valve and not report.ok
    u_max = CFG.actuator.u_max_v
    for v in valve:
        assert v["limit"] == u_max and v["value"] > u_max and 1 <= v["link"] <= 6
        assert 0.0 <= v["t"] <= 1.0 and "V" in v["detail"]
    # The demand is |k·τ·ṙ| with k of (46) at the sample's static forces, for any τ.
    times, poses = fast.sampled(DT)
    ls = inverse_kinematics_batch(GEOM, poses)
    model = StaticsModel.build(CFG, GEOM, Payload())
    f = np.array([static_forces(model, q).f_p for q in poses])
    push, pull = CFG.actuator.push_capacity + f, CFG.actuator.pull_capacity - f
    demand = feedforward_demand(CFG, times, ls, push, pull)
    rdot = link_rates(ls, times)
    i = len(times) // 4
    np.testing.assert_allclose(demand[i], np.abs(computed_force_gain(0.16, f[i], rdot[i], CFG.actuator)
                                                 * 0.16 * rdot[i]), rtol=1e-9)
    worst = max(valve, key=lambda v: v["value"])
    assert worst["value"] == pytest.approx(float(np.nanmax(demand)), rel=1e-9)


def test_at_the_envelopes_speed_limit_the_feedforward_asks_speed_margin_times_u_max():
    """The on-line speed rule bounds |ṙ| by speed_margin × the valve's speed at ±u_max: the
    feedforward's demand there is speed_margin·u_max (section 21)."""
    model = StaticsModel.build(CFG, GEOM, Payload())
    f = static_forces(model, NEUTRAL).f_p
    act = CFG.actuator
    for sign in (1.0, -1.0):
        margin = act.push_capacity + f if sign > 0 else act.pull_capacity - f
        speed = sign * CFG.safety.speed_margin * act.c_w * act.u_max_v / act.area_factor * np.sqrt(margin)
        np.testing.assert_allclose(np.abs(feedforward_voltage(f, speed, act)),
                                   CFG.safety.speed_margin * act.u_max_v, rtol=1e-12)
