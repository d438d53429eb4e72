"""Orientation from strapdown rate gyros, eq. (34)-(37) (docs/SPEC.md section 8).

Sources: "paper" (Table 1 gyro scaling, eq. (35)-(37)), "SPEC" (docs/SPEC.md), "closed form", "property".
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.config import SensorsConfig, load_config
from control_core.errors import NonFiniteInput
from control_core.model.kinematics import rotation_matrix
from control_core.model.orientation import (GyroOrientation, body_rates, euler_rates, gyro_volts_to_rates,
                                      integrate_step, rates_to_gyro_volts)

SENSORS = load_config().sensors
RAD_PER_V = math.radians(50.0) / 2.5  # Table 1: ±2.5 V ↔ ±50 °/s

angles_st = st.tuples(st.floats(-math.pi, math.pi), st.floats(-1.4, 1.4), st.floats(-math.pi, math.pi)).map(np.array)
rates_st = st.tuples(*[st.floats(-2.0, 2.0)] * 3).map(np.array)


def test_paper_gyro_scaling():
    """Paper Table 1: ±2.5 V ↔ ±50 °/s, i.e. 20 °/s per volt."""
    np.testing.assert_allclose(gyro_volts_to_rates(np.array([2.5, -2.5, 1.0]), SENSORS),
                               np.radians([50.0, -50.0, 20.0]), rtol=1e-15)


@given(st.tuples(*[st.floats(-2.5, 2.5)] * 3))
@settings(max_examples=50, deadline=None)
def test_gyro_scaling_round_trip(volts):
    """Property: rates_to_gyro_volts inverts gyro_volts_to_rates."""
    v = np.array(volts)
    np.testing.assert_allclose(rates_to_gyro_volts(gyro_volts_to_rates(v, SENSORS), SENSORS), v, atol=1e-14)


def test_gyro_scaling_follows_the_configuration():
    """Property: a ±5 V ↔ ±100 °/s sensor gives the same 20 °/s per volt; ±5 V ↔ ±50 °/s gives 10."""
    np.testing.assert_allclose(gyro_volts_to_rates(np.ones(3), SensorsConfig(gyro_full_scale_v=5.0,
                                                                            gyro_full_scale_dps=100.0)),
                               math.radians(20.0), rtol=1e-15)
    np.testing.assert_allclose(gyro_volts_to_rates(np.ones(3), SensorsConfig(gyro_full_scale_v=5.0)),
                               math.radians(10.0), rtol=1e-15)


@given(angles_st, rates_st)
@settings(max_examples=200, deadline=None)
def test_euler_rates_inverts_body_rates(angles, rates):
    """Property: (36) ∘ (35) = identity and (35) ∘ (36) = identity (away from β = ±90°)."""
    np.testing.assert_allclose(euler_rates(angles, body_rates(angles, rates)), rates, atol=1e-12 / math.cos(angles[1]) ** 2)
    np.testing.assert_allclose(body_rates(angles, euler_rates(angles, rates)), rates, atol=1e-12 / math.cos(angles[1]) ** 2)


@given(angles_st, rates_st)
@settings(max_examples=100, deadline=None)
def test_body_rates_are_the_body_frame_angular_velocity(angles, rates):
    """Closed form (docs/SPEC.md section 8: the formulas are the body-frame rates): (35) equals the body
    angular velocity from Rᵀ·dR/dt = [ω]×, dR/dt by central differences of R(α, β, γ)."""
    h = 1e-6
    Rp = rotation_matrix(*(angles + h * rates))
    Rm = rotation_matrix(*(angles - h * rates))
    W = rotation_matrix(*angles).T @ (Rp - Rm) / (2 * h)
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(body_rates(angles, rates), omega, atol=1e-7)


def test_euler_rates_closed_form_at_zero_angles():
    """Closed form of (36) at α = β = γ = 0: [α̇, β̇, γ̇] = [R, Q, P]."""
    np.testing.assert_allclose(euler_rates(np.zeros(3), np.array([0.1, 0.2, 0.3])), [0.3, 0.2, 0.1], atol=1e-16)


def test_integrate_step_is_eq37():
    """Paper eq. (37): angles_n = angles_{n−1} + (36)(angles_{n−1}, rates_n)·Δt."""
    a0 = np.array([0.1, -0.2, 0.3])
    w = np.array([0.05, -0.04, 0.02])
    np.testing.assert_allclose(integrate_step(a0, w, 0.01), a0 + euler_rates(a0, w) * 0.01, rtol=1e-15)


@pytest.mark.parametrize("axis,angle_index", [(0, 2), (1, 1), (2, 0)])
@pytest.mark.parametrize("volts", [0.7, -1.3])
def test_constant_rate_about_one_axis_gives_the_closed_form_angle(axis, angle_index, volts):
    """Closed form: from zero angles, a constant body rate about one axis (roll P → γ, pitch Q →
    β, yaw R → α) integrated by (37) through GyroOrientation.update from volts gives angle = rate·t
    (the other two angles stay zero), with the bias of the initial test removed."""
    bias = np.array([0.012, -0.008, 0.02])
    gyro = GyroOrientation(SENSORS)
    rng = np.random.default_rng(7)
    noise = rng.normal(0, 0.003, size=(200, 3))
    noise -= noise.mean(axis=0)  # zero-mean noise: the average is exactly the bias
    for sample in noise:
        gyro.add_bias_sample(bias + sample)
    np.testing.assert_allclose(gyro.finish_initial_test(), bias, atol=1e-15)
    dt, n = 0.01, 300
    volts_in = bias.copy()
    volts_in[axis] += volts
    for _ in range(n):
        angles = gyro.update(volts_in, dt)
    expected = np.zeros(3)
    expected[angle_index] = volts * RAD_PER_V * dt * n
    np.testing.assert_allclose(angles, expected, rtol=1e-12, atol=1e-12)


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


@pytest.mark.parametrize("axis", [(0, 1, 0), (0, 0, 1), (0, 0.6, 0.8), (0.48, 0.6, 0.64)])
def test_integration_converges_to_the_exact_rotation(axis):
    """Closed form: from a tilted start R0, a constant body rate ω about a body axis n gives
    R(t) = R0·exp(ω t [n]×) (Rodrigues). (37) is a first-order method: the error falls in
    proportion to Δt."""
    a0 = np.array([0.2, -0.15, 0.1])
    n = np.array(axis, dtype=float)
    w = 0.3
    exact = rotation_matrix(*a0) @ _rodrigues(n, w * 1.0)
    errors = []
    for dt in (1e-2, 1e-3):
        a = a0.copy()
        for _ in range(int(round(1.0 / dt))):
            a = integrate_step(a, w * n, dt)
        errors.append(np.abs(rotation_matrix(*a) - exact).max())
    assert errors[1] < 2e-4
    assert 5 < errors[0] / errors[1] < 20


def test_roll_about_body_x_integrates_exactly_from_any_start():
    """Closed form: a body rate about X_P only changes γ (R = Rz·Ry·Rx(γ)), so (37) is exact:
    R(t) = R0·Rx(ω t) for any Δt."""
    a0 = np.array([0.2, -0.15, 0.1])
    a = a0.copy()
    for _ in range(100):
        a = integrate_step(a, np.array([0.3, 0.0, 0.0]), 0.01)
    np.testing.assert_allclose(rotation_matrix(*a), rotation_matrix(*a0) @ _rodrigues(np.array([1.0, 0, 0]), 0.3),
                               atol=1e-14)


@given(angles_st.filter(lambda a: abs(a[1]) < 1.2), st.tuples(*[st.floats(-2.5, 2.5)] * 3).map(np.array),
       st.tuples(*[st.floats(-0.1, 0.1)] * 3).map(np.array), st.floats(1e-4, 0.05))
@settings(max_examples=100, deadline=None)
def test_update_is_eq37_on_the_bias_corrected_rates(angles, volts, bias, dt):
    """Property: GyroOrientation.update (inlined for speed) equals integrate_step (37) applied to
    gyro_volts_to_rates(volts − bias)."""
    gyro = GyroOrientation(SENSORS, angles=angles)
    gyro.bias_v = bias
    expected = integrate_step(angles, gyro_volts_to_rates(volts - bias, SENSORS), dt)
    np.testing.assert_allclose(gyro.update(volts, dt), expected, rtol=1e-13, atol=1e-15)


def test_at_rest_with_the_bias_removed_nothing_moves():
    """Property: after the initial test, gyro outputs equal to the bias leave the angles unchanged."""
    gyro = GyroOrientation(SENSORS, angles=np.array([0.1, 0.05, -0.02]))
    for _ in range(10):
        gyro.add_bias_sample(np.array([0.01, 0.02, -0.03]))
    assert gyro.bias_samples == 10
    gyro.finish_initial_test()
    assert gyro.bias_samples == 0
    for _ in range(100):
        angles = gyro.update(np.array([0.01, 0.02, -0.03]), 0.01)
    np.testing.assert_allclose(angles, [0.1, 0.05, -0.02], atol=1e-15)


def test_finish_without_samples_keeps_the_bias():
    """Property: finishing an initial test without samples leaves the previous bias (zero at first)."""
    gyro = GyroOrientation(SENSORS)
    np.testing.assert_array_equal(gyro.finish_initial_test(), np.zeros(3))


def test_reset_sets_the_orientation():
    """Property: reset() sets the integration state (e.g. from full FK at rest)."""
    gyro = GyroOrientation(SENSORS)
    gyro.reset(np.array([0.3, 0.2, 0.1]))
    np.testing.assert_allclose(gyro.update(np.zeros(3), 0.01), [0.3, 0.2, 0.1], atol=1e-16)


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_bias_sample_is_refused(value):
    """Bad input: a NaN/inf gyro sample during the initial test raises NonFiniteInput."""
    gyro = GyroOrientation(SENSORS)
    with pytest.raises(NonFiniteInput):
        gyro.add_bias_sample(np.array([0.0, value, 0.0]))
    assert gyro.bias_samples == 0


@pytest.mark.parametrize("axis,name", [(0, "P"), (1, "Q"), (2, "R")])
def test_non_finite_gyro_reading_is_refused_and_keeps_the_state(axis, name):
    """Bad input: a NaN gyro reading raises NonFiniteInput naming the axis and does not corrupt the
    integrated angles (a NaN must never reach a valve)."""
    gyro = GyroOrientation(SENSORS, angles=np.array([0.1, 0.2, 0.3]))
    volts = np.zeros(3)
    volts[axis] = math.nan
    with pytest.raises(NonFiniteInput, match=rf"\b{name}\b"):
        gyro.update(volts, 0.01)
    np.testing.assert_array_equal(gyro.angles, [0.1, 0.2, 0.3])
