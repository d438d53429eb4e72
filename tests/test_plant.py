"""The simulated plant ("The simulated plant"; docs/SPEC.md sections 9 and 12).

Sources: "paper" (Hsu & Fong 2001, eq. numbers), "closed form" (derived in the test),
"property" (hypothesis or an invariant), "independent" (the same quantity computed another way
with the library's own kinematics/statics/hydraulics, not the plant's fused code).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.workspace import reachable

from control_core.config import load_config
from control_core.control.gains import computed_force_gain, tau_from_k_star
from control_core.errors import ForwardKinematicsError, LinkLengthError, NonFiniteInput
from control_core.model.hydraulics import link_velocity
from control_core.model.kinematics import (Geometry, forward_kinematics, inverse_kinematics,
                                     length_jacobian, rotation_matrix)
from control_core.model.orientation import body_rates, gyro_volts_to_rates
from control_core.hardware.sim.plant import (DEFAULT_INITIAL_POSE, GRAVITY_CM_S2, IdealPlant, RealisticPlant, make_plant,
                                trajectory_link_forces)
from control_core.hardware.sim.rigid_body import MassModel, PlantKinematics
from control_core.model.statics import (Payload, PointMass, StaticsModel, balanced_payload, static_forces,
                                  unbalanced_payload)

CFG = load_config()
GEOM = Geometry.from_config(CFG)
ACT = CFG.actuator
L0 = CFG.links.retracted_length_cm
BALANCED = balanced_payload(150.0)
UNBALANCED = unbalanced_payload(GEOM)
Z80 = np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])
DT = 0.01
PROPERTY = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])


def cfg_with(**plant) -> object:
    return CFG.model_copy(update={"plant": CFG.plant.model_copy(update=plant)})


poses = st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(70, 100), st.floats(-0.12, 0.12),
                  st.floats(-0.12, 0.12), st.floats(-0.12, 0.12)).map(np.array).filter(reachable)


# ---------------------------------------------------------------------------- ideal plant, (43)/(44)

def test_ideal_push_matches_eq43_closed_form_balanced():
    """paper eq. (43) with f = −57.4245 kgf at z = 80 (300 kgf at O_P): every link moves
    c_w sqrt(p_s a_1 + f)/sqrt(a_1³ + a_2³) · u · dt in one step, all equally."""
    p = make_plant("ideal", CFG, BALANCED, Z80)
    np.testing.assert_allclose(p.static_forces, -57.4245, atol=1e-4)
    xi0 = p.xi
    p.step(np.full(6, 1.0), DT)
    expected = ACT.c_w * math.sqrt(ACT.push_capacity - 57.42448) / ACT.area_factor * 1.0 * DT
    moved = p.xi - xi0
    np.testing.assert_allclose(moved, expected, rtol=2e-5)
    assert np.ptp(moved) < 1e-12
    np.testing.assert_allclose(p.pose[[0, 1, 3, 4, 5]], 0.0, atol=1e-9)


def test_ideal_pull_matches_eq44_closed_form():
    """paper eq. (44): pulling, ξ̇ = c_w sqrt(p_s a_2 − f)/sqrt(a_1³ + a_2³) · u (u < 0)."""
    p = make_plant("ideal", CFG, BALANCED, Z80)
    xi0 = p.xi
    p.step(np.full(6, -2.0), DT)
    expected = ACT.c_w * math.sqrt(ACT.pull_capacity + 57.42448) / ACT.area_factor * -2.0 * DT
    np.testing.assert_allclose(p.xi - xi0, expected, rtol=2e-5)
    assert np.all(p.xi_dot < 0)


def test_ideal_balanced_long_run_stays_symmetric():
    """closed form: balanced payload, equal u → all six links stay equal and the platform only
    rises (no x, y or rotation), for 2 s from the fully retracted pose."""
    p = make_plant("ideal", CFG, BALANCED)
    for _ in range(200):
        p.step(np.full(6, 0.8), DT)
    assert np.ptp(p.xi) < 1e-9
    np.testing.assert_allclose(p.pose[[0, 1, 3, 4, 5]], 0.0, atol=1e-9)
    assert p.pose[2] > 70.0


def test_ideal_speed_is_eq43_44_of_true_static_forces_unbalanced():
    """independent: at the end of every step xi_dot equals hydraulics.link_velocity(u, f) with f
    the library's static_forces of the plant's pose (unbalanced payload, mixed push/pull)."""
    p = make_plant("ideal", CFG, UNBALANCED, Z80)
    model = StaticsModel.build(CFG, GEOM, UNBALANCED)
    u = np.array([1.5, -0.7, 0.4, 2.0, -1.2, 0.9])
    for _ in range(30):
        p.step(u, DT)
        f = static_forces(model, p.pose).f_p
        np.testing.assert_allclose(p.static_forces, f, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(p.xi_dot, link_velocity(u, f, ACT), rtol=1e-10)
        np.testing.assert_allclose(inverse_kinematics(GEOM, p.pose) - L0, p.xi, atol=1e-6)


def test_ideal_integration_accuracy_against_rk4_reference():
    """independent: 0.5 s of (43)/(44) with u held per 10 ms period (changing each period, links
    moving at up to ~10 cm/s, 16 cm in all), against RK4 at 1 ms on the library's FK +
    static_forces + link_velocity: within 1e-4 cm (measured 3e-5 cm: the plant's force trend
    inside a period is extrapolated from the previous period)."""
    model = StaticsModel.build(CFG, GEOM, UNBALANCED)
    p = make_plant("ideal", CFG, UNBALANCED, Z80)
    xi = p.xi.copy()
    guess = Z80.copy()

    def rate(x, u):
        nonlocal guess
        guess = forward_kinematics(GEOM, x + L0, guess).pose
        return link_velocity(u, static_forces(model, guess).f_p, ACT)

    for n in range(50):
        u = np.array([2.0, 1.0, 1.5, 0.5, 2.5, 3.0]) * (1.0 + 0.3 * math.sin(n / 5.0))
        p.step(u, DT)
        h = 0.001
        for _ in range(10):
            k1 = rate(xi, u)
            k2 = rate(xi + 0.5 * h * k1, u)
            k3 = rate(xi + 0.5 * h * k2, u)
            k4 = rate(xi + h * k3, u)
            xi = xi + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(p.xi, xi, atol=1e-4)


def test_ideal_computed_force_gain_gives_first_order_response():
    """paper eq. (47): with the computed-force gain (46) on the true static forces, each link obeys
    the sampled first-order system ξ_{n+1} = ξ_n + (dt/τ)(r − ξ_n) to 1e-4 cm over 3 s, with the
    unbalanced payload (the coupling vanishes)."""
    p = make_plant("ideal", CFG, UNBALANCED)
    tau = tau_from_k_star(1.8, -57.4245, ACT)
    ideal = p.xi.copy()
    for n in range(300):
        r = inverse_kinematics(GEOM, np.array([0, 0, 65 + 6 * min(n * DT, 5.0), 0, 0, 0])) - L0
        e = r - p.xi
        u = computed_force_gain(tau, p.static_forces, e, ACT) * e
        p.step(u, DT)
        ideal = ideal + DT / tau * (r - ideal)
        assert np.max(np.abs(p.xi - ideal)) < 1e-4
    assert np.ptp(p.xi) < 1e-4


def test_ideal_constant_gain_shows_the_coupling():
    """paper, Experiment 1 (constant gain k* = 1.8, unbalanced payload): the links spread by a
    few mm (the plant's real coupling), not zero."""
    p = make_plant("ideal", CFG, UNBALANCED)
    spread = 0.0
    for n in range(300):
        r = inverse_kinematics(GEOM, np.array([0, 0, 65 + 6 * n * DT, 0, 0, 0])) - L0
        p.step(1.8 * (r - p.xi), DT)
        spread = max(spread, np.ptp(p.xi))
    assert 0.1 < spread < 2.0


def test_stall_when_margin_not_positive_no_nan():
    """paper (43)/(44), docs/SPEC.md section 9: a push margin p_s a_1 + f <= 0 is a physical stall: the link does
    not extend (speed 0), the flag is set, nothing is NaN; pulling still works."""
    heavy = balanced_payload(1600.0)
    p = make_plant("ideal", CFG, heavy, Z80)
    assert np.all(ACT.push_capacity + p.static_forces <= 0)
    xi0 = p.xi
    p.step(np.full(6, 3.0), DT)
    np.testing.assert_array_equal(p.xi, xi0)
    assert p.stalled.all()
    assert np.all(np.isfinite(p.xi_dot)) and np.all(p.xi_dot == 0)
    p.step(np.full(6, -1.0), DT)
    assert np.all(p.xi < xi0) and not p.stalled.any()
    q = make_plant("realistic", CFG, heavy, Z80, seed=1)
    q.step(np.full(6, 3.0), DT)
    assert q.stalled.all() and np.all(np.isfinite(q.xi)) and np.all(q.xi_dot == 0)


def test_end_stops_hold_the_stroke():
    """property: retracting at the fully retracted pose does not go below the stroke (the link
    length range minus its tolerance); the link is flagged at its end stop."""
    p = make_plant("ideal", CFG, BALANCED)
    p.step(np.full(6, -2.0), DT)
    lo = CFG.links.min_length_cm - CFG.links.length_tolerance_cm
    assert np.all(p.lengths >= lo - 1e-12)
    p.step(np.full(6, -2.0), DT)
    assert p.at_end_stop.all() and np.all(p.xi_dot == 0)


# ---------------------------------------------------------------------------- sensors

def test_ideal_lvdt_scale():
    """paper Table 1: LVDT 0.2 V per cm of ξ_i, exactly, on the ideal plant."""
    p = make_plant("ideal", CFG, UNBALANCED)
    for _ in range(20):
        p.step(np.array([1, 2, 3, 1, 2, 3.0]), DT)
    lvdt, _ = p.sensors()
    np.testing.assert_allclose(lvdt, 0.2 * p.xi, rtol=0, atol=1e-15)


def test_ideal_gyro_matches_finite_difference_rotation_rate():
    """independent: the gyro volts are the body rates (35) of the motion at ±2.5 V ↔ ±50 °/s:
    compared with the rotation R(t)ᵀR(t+h) over a tiny step (h = 1e-6 s) with the same u."""
    p = make_plant("ideal", CFG, UNBALANCED, Z80)
    u = np.array([3.0, -2.0, 1.0, -1.0, 2.5, -3.0])
    p.step(u, DT)
    _, gyro_v = p.sensors()
    R0 = rotation_matrix(*p.pose[3:])
    h = 1e-6
    p.step(u, h)
    dR = R0.T @ rotation_matrix(*p.pose[3:])
    w_body = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (2 * h)
    np.testing.assert_allclose(gyro_volts_to_rates(gyro_v, CFG.sensors), w_body, rtol=1e-4, atol=1e-7)
    # and with the library's (35) from the Euler rates J⁻¹ ξ̇:
    q_dot = np.linalg.solve(length_jacobian(GEOM, p.pose), p.xi_dot)
    np.testing.assert_allclose(p.body_rates, body_rates(p.pose[3:], q_dot[3:]), rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(np.degrees(w_body))) > 1.0        # a real rotation was tested


def test_gyro_scale_known_rate():
    """paper Table 1: a body rate of 10 °/s reads 0.5 V (±2.5 V ↔ ±50 °/s)."""
    p = make_plant("ideal", CFG, BALANCED, Z80)
    p._twist = np.array([0, 0, 0, 0, 0, math.radians(10.0)])   # pure yaw at the level pose
    p._sample()
    np.testing.assert_allclose(p.sensors()[1], [0.0, 0.0, 0.5], atol=1e-12)


def test_realistic_lvdt_quantised_and_noisy():
    """docs/SPEC.md section 12: 12-bit ADC over ±10 V (LSB 4.88 mV) and ≈ 2 mV RMS white noise."""
    p = make_plant("realistic", CFG, BALANCED, Z80, seed=4)
    lsb = 20.0 / 4096
    dev = []
    for _ in range(400):
        p.step(np.zeros(6), DT)
        lvdt, _ = p.sensors()
        np.testing.assert_allclose(lvdt / lsb, np.round(lvdt / lsb), atol=1e-9)
        dev.append(lvdt - 0.2 * p.xi)
    rms = float(np.sqrt(np.mean(np.square(dev))))
    assert 0.0015 < rms < 0.0035             # sqrt(2² + 4.88²/12) ≈ 2.45 mV


def test_realistic_gyro_bias_cold_start_and_warm_up():
    """docs/SPEC.md section 12: gyro bias ≈ 0.2 °/s at a cold start, decaying (τ ≈ 120 s) to ≈ 0.05 °/s;
    the mean reading at rest shows the cold bias."""
    p = make_plant("realistic", CFG, BALANCED, Z80, seed=5)
    readings = []
    for _ in range(200):
        p.step(np.zeros(6), DT)
        readings.append(p.sensors()[1])
    mean_dps = np.degrees(gyro_volts_to_rates(np.mean(readings, axis=0), CFG.sensors))
    np.testing.assert_allclose(np.abs(mean_dps), 0.2, atol=0.04)
    for _ in range(60):
        p.step(np.zeros(6), 10.0)
    assert np.all(np.abs(p.gyro_bias_dps) < 0.12)
    assert np.all(np.abs(p.gyro_bias_dps) > 0.0)


def test_realistic_gyro_saturates():
    """docs/SPEC.md section 12: the gyro output clips at ±2.5 V (here with a 1 °/s full scale so that an
    ordinary motion exceeds it)."""
    cfg = CFG.model_copy(update={"sensors": CFG.sensors.model_copy(update={"gyro_full_scale_dps": 1.0})})
    p = make_plant("realistic", cfg, UNBALANCED, Z80, seed=1)
    u = np.array([6.0, -6.0, 6.0, -6.0, 6.0, -6.0])
    peak = 0.0
    for _ in range(20):
        p.step(u, DT)
        g = p.sensors()[1]
        assert np.all(np.abs(g) <= 2.5)
        peak = max(peak, float(np.max(np.abs(g))))
    assert peak == 2.5


# ---------------------------------------------------------------------------- realistic plant

def test_realistic_deterministic_for_a_seed():
    """property: the same seed and inputs give bit-identical states and sensor samples."""
    a = make_plant("realistic", CFG, UNBALANCED, seed=7)
    b = make_plant("realistic", CFG, UNBALANCED, seed=7)
    for n in range(50):
        u = np.array([1.0, 2.0, 1.5, 0.5, 2.5, 1.0]) * math.cos(n / 10)
        a.step(u, DT)
        b.step(u, DT)
        for x, y in zip(a.sensors(), b.sensors()):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.pose, b.pose)
    np.testing.assert_array_equal(a.dynamic_forces, b.dynamic_forces)


def test_realistic_different_seeds_differ():
    """property: another seed draws other per-link c_w/friction (within ±5 %) and other noise."""
    a = make_plant("realistic", CFG, UNBALANCED, seed=1)
    b = make_plant("realistic", CFG, UNBALANCED, seed=2)
    assert not np.array_equal(a.c_w, b.c_w)
    for p in (a, b):
        assert np.all(np.abs(p.c_w / ACT.c_w - 1) <= 0.05)
        assert np.all(np.abs(p.coulomb_kgf / 5.0 - 1) <= 0.05)
        assert np.all(np.abs(p.viscous_kgf_s_cm / 0.5 - 1) <= 0.05)
    for _ in range(5):
        a.step(np.ones(6), DT)
        b.step(np.ones(6), DT)
    assert not np.array_equal(a.sensors()[0], b.sensors()[0])
    assert not np.array_equal(a.xi, b.xi)


def test_realistic_friction_makes_links_slower_than_ideal():
    """docs/SPEC.md section 11 (the paper's hardware was slower than the ideal): with the same u, every
    link of the realistic plant (no per-link spread) lags the ideal plant, push and pull."""
    cfg = cfg_with(spread_pct=0.0)
    for u in (np.full(6, 2.0), np.full(6, -2.0)):
        start = np.array([0, 0, 85.0, 0, 0, 0])
        ideal = make_plant("ideal", cfg, UNBALANCED, start)
        real = make_plant("realistic", cfg, UNBALANCED, start, seed=1)
        for _ in range(50):
            ideal.step(u, DT)
            real.step(u, DT)
        d_ideal, d_real = ideal.xi - ideal_start(start), real.xi - ideal_start(start)
        assert np.all(np.abs(d_real) < np.abs(d_ideal))
        assert np.all(np.abs(d_real) > 0.8 * np.abs(d_ideal))


def ideal_start(q):
    return inverse_kinematics(GEOM, q) - L0


def test_realistic_reduces_to_eq43_without_friction_lag_or_spread():
    """closed form: with friction, valve lag and spread set to zero and a constant u, the
    realistic plant's links move as (43)/(44) (the ideal plant) up to the small inertial forces
    of the curved motion (measured 6.5e-3 cm over 11-19 cm of travel in 1 s)."""
    cfg = cfg_with(spread_pct=0.0, coulomb_friction_kgf=0.0, viscous_friction_kgf_s_cm=0.0, valve_lag_s=0.0)
    start = np.array([0, 0, 80.0, 0, 0, 0])
    ideal = make_plant("ideal", cfg, UNBALANCED, start)
    real = make_plant("realistic", cfg, UNBALANCED, start, seed=1)
    u = np.array([1.0, 0.5, 1.5, -0.5, 1.0, 2.0])
    for _ in range(100):
        ideal.step(u, DT)
        real.step(u, DT)
    np.testing.assert_allclose(real.xi, ideal.xi, atol=0.02)
    np.testing.assert_allclose(real.dynamic_forces, real.static_forces, atol=0.5)


def test_realistic_valve_saturation_at_10_v():
    """docs/SPEC.md section 12: the amplifier input saturates at ±10 V: 20 V moves exactly as 10 V."""
    a = make_plant("realistic", CFG, UNBALANCED, Z80, seed=3)
    b = make_plant("realistic", CFG, UNBALANCED, Z80, seed=3)
    c = make_plant("realistic", CFG, UNBALANCED, Z80, seed=3)
    u = np.array([1, -1, 1, -1, 1, 1.0])
    for _ in range(10):
        a.step(10.0 * u, DT)
        b.step(20.0 * u, DT)
        c.step(5.0 * u, DT)
    np.testing.assert_array_equal(a.xi, b.xi)
    assert np.all(np.abs(c.xi - a.xi) > 0.1)
    np.testing.assert_allclose(np.abs(a.spool), 10.0 * (1 - math.exp(-0.1 / CFG.plant.valve_lag_s)), rtol=1e-9)


def test_realistic_valve_lag_first_order():
    """docs/SPEC.md section 12: the spool follows a first-order lag (≈ 10 ms) of the held input."""
    p = make_plant("realistic", CFG, BALANCED, Z80, seed=1)
    p.step(np.full(6, 4.0), DT)
    np.testing.assert_allclose(p.spool, 4.0 * (1 - math.exp(-DT / CFG.plant.valve_lag_s)), rtol=1e-12)


def test_static_equals_dynamic_at_rest_and_differs_while_accelerating():
    """paper section 11 (static vs dynamic forces): at rest the dynamic forces equal the static
    ones to 1e-6 relative, and the static ones equal statics.static_forces of the true pose; while
    the valves open (the links accelerate) they differ."""
    model = StaticsModel.build(CFG, GEOM, UNBALANCED)
    p = make_plant("realistic", CFG, UNBALANCED, Z80, seed=2)
    for _ in range(5):
        p.step(np.zeros(6), DT)
    f_lib = static_forces(model, p.pose).f_p
    np.testing.assert_allclose(p.static_forces, f_lib, rtol=1e-9)
    np.testing.assert_allclose(p.dynamic_forces, p.static_forces, rtol=1e-6)
    p.step(np.full(6, 3.0), DT)
    diff = p.dynamic_forces - p.static_forces
    assert np.max(np.abs(diff)) > 0.5
    # accelerating upwards needs more compression (more negative f) on average
    assert np.mean(diff) < 0


def test_realistic_spread_experiment1_constant_vs_computed_force():
    """paper, Experiment 1 (48) with the unbalanced payload (150 kgf at P_1): on the realistic plant
    a simple loop (LVDT feedback, u saturated at ±10 V) spreads the links by a few mm to ~2 cm with
    the constant gain k* = 1.8, and by at most 40 % of that with the computed-force gain (46)
    (τ = 0.1629 s from (49); forces from the true pose's statics). The paper measured 2.393 and
    0.952 cm on hardware."""
    tau = tau_from_k_star(1.8, -57.4245, ACT)
    spreads = {}
    for ctrl in ("constant", "computed_force"):
        p = make_plant("realistic", CFG, UNBALANCED, seed=1)
        worst = 0.0
        for n in range(600):
            xi_meas = p.sensors()[0] / 0.2
            r = inverse_kinematics(GEOM, np.array([0, 0, 65 + 6 * min(n * DT, 5.0), 0, 0, 0])) - L0
            e = r - xi_meas
            k = 1.8 if ctrl == "constant" else computed_force_gain(tau, p.static_forces, e, ACT)
            p.step(np.clip(k * e, -10, 10), DT)
            worst = max(worst, float(np.ptp(p.xi)))
        spreads[ctrl] = worst
    assert 0.2 < spreads["constant"] < 2.0
    assert spreads["computed_force"] <= 0.4 * spreads["constant"]


def test_bad_inputs():
    """Bad inputs get typed errors: NaN u (nothing integrated), wrong shape, dt <= 0, unknown
    kind, initial pose outside the link range or not finite."""
    p = make_plant("realistic", CFG, UNBALANCED, seed=1)
    t0, xi0 = p.time, p.xi
    with pytest.raises(NonFiniteInput, match="u3"):
        p.step(np.array([0, 0, np.nan, 0, 0, 0.0]), DT)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        p.step(np.zeros(5), DT)
    with pytest.raises(ValueError, match="dt"):
        p.step(np.zeros(6), 0.0)
    assert p.time == t0 and np.array_equal(p.xi, xi0)
    with pytest.raises(ValueError, match="kind"):
        make_plant("perfect", CFG)
    with pytest.raises(LinkLengthError, match="link"):
        make_plant("ideal", CFG, initial_pose=np.array([0, 0, 60.0, 0, 0, 0]))
    with pytest.raises(NonFiniteInput):
        make_plant("ideal", CFG, initial_pose=np.array([0, 0, np.inf, 0, 0, 0]))


def test_set_payload_changes_forces():
    """property: the plant's payload can be changed; the static forces follow statics."""
    p = make_plant("ideal", CFG, Payload(), Z80)
    f_bare = p.static_forces
    p.set_payload(BALANCED)
    np.testing.assert_allclose(p.static_forces, -57.4245, atol=1e-4)
    assert np.all(f_bare > p.static_forces)


def test_default_initial_pose_is_fully_retracted():
    """paper, Experiment 1: the plant starts at [0, 0, 65, 0, 0, 0], l_i = 74.6751 cm."""
    for kind in ("ideal", "realistic"):
        p = make_plant(kind, CFG, UNBALANCED)
        np.testing.assert_array_equal(p.pose, DEFAULT_INITIAL_POSE)
        np.testing.assert_allclose(p.lengths, 74.6751, atol=1e-4)
        assert isinstance(p, IdealPlant if kind == "ideal" else RealisticPlant)


# ---------------------------------------------------------------- fused kinematics, statics, dynamics

@PROPERTY
@given(q=poses)
def test_fast_kinematics_agree_with_library(q):
    """independent: the plant's fused IK/FK/Jacobian equal kinematics.inverse_kinematics,
    forward_kinematics and length_jacobian."""
    kin = PlantKinematics(GEOM)
    fr = kin.frame(q)
    np.testing.assert_allclose(fr.l, inverse_kinematics(GEOM, q), rtol=1e-13)
    np.testing.assert_allclose(fr.Jq_inv @ length_jacobian(GEOM, q), np.eye(6), atol=1e-9)
    near = kin.frame(q + np.array([0.05, -0.05, 0.1, 0.002, -0.002, 0.001]))
    solved = kin.solve(fr.l, near.q, near)
    np.testing.assert_allclose(inverse_kinematics(GEOM, solved.q), fr.l, atol=1e-6)
    np.testing.assert_allclose(solved.q, q, atol=1e-5)


@PROPERTY
@given(q=poses, w=st.floats(10, 300), x=st.floats(-40, 40), y=st.floats(-40, 40))
def test_static_forces_agree_with_statics(q, w, x, y):
    """independent: the plant's static forces (Jᵀ f = loads, moments about O_P) equal
    statics.static_forces (D f = p, eq. (31)) for any pose and payload, to 1e-9 relative."""
    payload = Payload((PointMass(w, (x, y, 3.0)),))
    kin = PlantKinematics(GEOM)
    f = MassModel(CFG, payload).static_forces(kin.frame(q))
    ref = static_forces(StaticsModel.build(CFG, GEOM, payload), q).f_p
    np.testing.assert_allclose(f, ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)))


def test_fast_fk_refuses_unreachable_lengths():
    """property: unreachable lengths raise ForwardKinematicsError, never a garbage pose."""
    kin = PlantKinematics(GEOM)
    fr = kin.frame(Z80)
    with pytest.raises(ForwardKinematicsError):
        kin.solve(np.array([75.0, 124.0, 75.0, 124.0, 75.0, 124.0]) * np.array([1, 1, 1, 1, 1, 0.5]), Z80, fr)


def test_dynamic_forces_vertical_acceleration_closed_form():
    """closed form: a pure vertical motion z(t) with massless links: every axial force is the
    static one scaled by (g + z̈)/g (Newton for the platform + payload)."""
    cfg = CFG.model_copy(update={"weights": CFG.weights.model_copy(update={"link_kgf": 0.0})})
    t = np.linspace(0.0, 1.0, 1001)
    z = 80.0 + 5.0 * np.sin(2 * np.pi * t)
    poses_ = np.zeros((t.size, 6))
    poses_[:, 2] = z
    f_s, f_d = trajectory_link_forces(cfg, UNBALANCED, t, poses_)
    z_dd = -5.0 * (2 * np.pi) ** 2 * np.sin(2 * np.pi * t)
    inner = slice(5, -5)
    np.testing.assert_allclose(f_d[inner], f_s[inner] * (1 + z_dd[inner, None] / GRAVITY_CM_S2), rtol=2e-4)


def test_dynamic_forces_power_balance():
    """independent (work-energy theorem): for a smooth 6-DOF motion with massless links, the
    power of the link forces on the platform, −Σ f_i ξ̇_i, equals d/dt of its kinetic plus
    potential energy (platform disc + unbalanced payload)."""
    cfg = CFG.model_copy(update={"weights": CFG.weights.model_copy(update={"link_kgf": 0.0})})
    t = np.linspace(0.0, 1.0, 2001)
    s = np.sin(2 * np.pi * t)
    c = np.cos(3 * np.pi * t)
    poses_ = np.stack([4 * s, 3 * c, 85 + 4 * s * c, 0.08 * c, 0.06 * s, -0.07 * s * c], axis=1)
    f_s, f_d = trajectory_link_forces(cfg, UNBALANCED, t, poses_)
    lengths = np.array([inverse_kinematics(GEOM, q) for q in poses_])
    l_dot = np.gradient(lengths, t, axis=0, edge_order=2)
    power = -np.einsum("ni,ni->n", f_d, l_dot)
    # energy: m = W/g; T = ½ m |v_C|² + ½ ω_Bᵀ I_B ω_B; V = W z_C
    mass = MassModel(cfg, UNBALANCED)
    R = np.array([rotation_matrix(*q[3:]) for q in poses_])
    c_b = poses_[:, :3] + np.einsum("nij,j->ni", R, mass.com)
    v_c = np.gradient(c_b, t, axis=0, edge_order=2)
    R_dot = np.gradient(R, t, axis=0, edge_order=2)
    W_skew = np.einsum("nij,nkj->nik", R_dot, R)      # Ṙ Rᵀ = [ω]×
    omega = np.stack([W_skew[:, 2, 1], W_skew[:, 0, 2], W_skew[:, 1, 0]], axis=1)
    I_b = np.einsum("nij,jk,nlk->nil", R, mass.inertia_p, R)
    energy = (0.5 * mass.mass * np.einsum("ni,ni->n", v_c, v_c)
              + 0.5 * np.einsum("ni,nij,nj->n", omega, I_b, omega) + mass.total_weight * c_b[:, 2])
    e_dot = np.gradient(energy, t, edge_order=2)
    inner = slice(10, -10)
    scale = np.max(np.abs(power[inner]))
    np.testing.assert_allclose(power[inner], e_dot[inner], atol=2e-3 * scale)


def test_trajectory_forces_experiment1_static_approximation():
    """paper section 11: along Experiment 1 (constant speed, away from its two kinks) the dynamic
    and static link forces differ by far less than 1e-3 % of the largest force."""
    t = np.arange(0.0, 6.0 + 1e-9, 0.01)
    z = np.where(t <= 5.0, 65.0 + 6.0 * t, 95.0)
    q = np.zeros((t.size, 6))
    q[:, 2] = z
    f_s, f_d = trajectory_link_forces(CFG, UNBALANCED, t, q)
    smooth = (np.abs(t - 0.0) > 0.025) & (np.abs(t - 5.0) > 0.025)
    assert np.max(np.abs(f_d - f_s)[smooth]) / np.max(np.abs(f_s)) < 1e-5
    with pytest.raises(ValueError):
        trajectory_link_forces(CFG, UNBALANCED, t[::-1], q)
