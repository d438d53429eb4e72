"""Controllers (45), (46) and τ from k* (49) (docs/SPEC.md section 10).

Sources: "paper" (Hsu & Fong 2001, text after (49) and (52), eq. (50), (53)), "SPEC" (docs/SPEC.md, its
erratum for (53)), "closed form", "property".
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.config import load_config
from control_core.control.gains import computed_force_gain, constant_gain, control_signal, tau_from_k_star
from control_core.errors import LoadMarginFault
from control_core.model.kinematics import Geometry
from control_core.model.statics import StaticsModel, balanced_payload, static_forces

CFG = load_config()
ACT = CFG.actuator
GEOM = Geometry.from_config(CFG)
BALANCED = StaticsModel.build(CFG, GEOM, balanced_payload(150.0))

#: The paper prints τ = 0.1629 s where (49) gives 0.16279 s for f* = −57.4245 kgf (its printed
#: value is 1.1e-4 s off the formula), and 0.1621 s where (49) gives 0.16212 s. 2e-4 s covers
#: that rounding; the unrounded values are checked to 1e-6 s as well.
TAU_TOL = 2e-4


def test_paper_tau_at_z80():
    """Paper, after (49): k* = 1.8 and f* = −57.4245 kgf give τ = 0.1629 s (tolerance: the
    paper rounds; the formula gives 0.16279 s)."""
    tau = tau_from_k_star(1.8, -57.4245, ACT)
    assert abs(tau - 0.1629) <= TAU_TOL
    assert tau == pytest.approx(0.162791, abs=1e-6)


def test_paper_tau_at_z90():
    """Paper, after (52): k* = 1.8 and f* = −55.94 kgf give τ = 0.1621 s (formula: 0.16212 s)."""
    tau = tau_from_k_star(1.8, -55.94, ACT)
    assert abs(tau - 0.1621) <= TAU_TOL
    assert tau == pytest.approx(0.162117, abs=1e-6)


def test_tau_from_the_computed_balanced_forces():
    """Paper, Experiments 1 and 2: τ from k* = 1.8 with f* computed by the statics (150 kgf at O_P)
    at z = 80 and z = 90 cm: 0.1629 s and 0.1621 s."""
    f80 = static_forces(BALANCED, np.array([0, 0, 80.0, 0, 0, 0])).f_p[0]
    f90 = static_forces(BALANCED, np.array([0, 0, 90.0, 0, 0, 0])).f_p[0]
    assert abs(tau_from_k_star(CFG.control.k_star, f80, ACT) - 0.1629) <= TAU_TOL
    assert abs(tau_from_k_star(CFG.control.k_star, f90, ACT) - 0.1621) <= TAU_TOL


def test_paper_gain_constant_eq50():
    """Paper, eq. (50): sqrt(a_1³+a_2³)/(τ c_w) = 24.02 for τ = 0.1629 s (formula: 24.012; the
    paper rounds, so 0.01)."""
    assert ACT.area_factor / (0.1629 * ACT.c_w) == pytest.approx(24.02, abs=0.01)


def test_spec_erratum_gain_constant_eq53():
    """docs/SPEC.md section 10 erratum for (53): for τ = 0.1621 s the constant is 24.13, not the printed 24.02."""
    value = ACT.area_factor / (0.1621 * ACT.c_w)
    assert value == pytest.approx(24.13, abs=0.005)
    assert abs(value - 24.02) > 0.1


def test_computed_force_gain_is_eq50():
    """Paper, eq. (50): k_i = 24.02/sqrt(235.62 + f) when r − ξ >= 0, 24.02/sqrt(151.01 − f) when < 0
    (τ = 0.1629 s; 0.1 % for the paper's rounding of 24.02, 235.62 and 151.01)."""
    f = np.array([-112.45, -23.72, -67.95, -20.74, 8.13, -127.81])
    e = np.array([1.0, -1.0, 0.0, -0.2, 2.0, -3.0])
    k = computed_force_gain(0.1629, f, e, ACT)
    expected = np.where(e >= 0, 24.02 / np.sqrt(235.62 + f), 24.02 / np.sqrt(151.01 - f))
    np.testing.assert_allclose(k, expected, rtol=1e-3)
    assert k.shape == (6,)


def test_computed_force_gain_at_the_operating_point_is_k_star():
    """Closed form: τ is chosen by (49) so that the push gain (46) at f* is exactly k*."""
    for f_star in (-57.4245, -55.94, 0.0, -150.0):
        tau = tau_from_k_star(1.8, f_star, ACT)
        k = computed_force_gain(tau, np.full(6, f_star), np.ones(6), ACT)
        np.testing.assert_allclose(k, 1.8, rtol=1e-14)


def test_zero_error_uses_the_push_gain():
    """Paper, (46): r − ξ = 0 belongs to the push branch (>= 0)."""
    f = np.full(6, -57.4245)
    np.testing.assert_array_equal(computed_force_gain(0.2, f, np.zeros(6), ACT),
                                  computed_force_gain(0.2, f, np.ones(6), ACT))


def test_heavier_load_gets_a_larger_push_gain():
    """Closed form: a link in heavier compression (f more negative) has a smaller push margin and a
    larger push gain, a smaller pull gain (how (46) copes with the unbalanced payload)."""
    f = np.array([-10.0, -50.0, -100.0, -150.0, -200.0, -230.0])
    push = computed_force_gain(0.1629, f, np.ones(6), ACT)
    pull = computed_force_gain(0.1629, f, -np.ones(6), ACT)
    assert np.all(np.diff(push) > 0) and np.all(np.diff(pull) < 0)


def test_constant_gain_and_control_signal():
    """Paper, (45) with the constant gain k* = 1.8: u_i = 1.8 (r_i − ξ_i), V."""
    r = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    xi = np.array([0.5, 2.5, 3.0, 0.0, 10.0, 6.5])
    k = constant_gain(1.8, r - xi)
    np.testing.assert_array_equal(k, np.full(6, 1.8))
    np.testing.assert_allclose(control_signal(k, r, xi), 1.8 * (r - xi), rtol=1e-15)


@given(st.floats(0.01, 20.0), st.floats(-230.0, 100.0))
@settings(max_examples=100, deadline=None)
def test_tau_inverts_the_push_gain(k_star, f_star):
    """Property: (49) is the push branch of (46) solved for τ, for any k* and f* with margin > 0."""
    tau = tau_from_k_star(k_star, f_star, ACT)
    assert tau > 0
    assert ACT.area_factor / (tau * ACT.c_w * math.sqrt(ACT.push_capacity + f_star)) == pytest.approx(k_star, rel=1e-12)


@pytest.mark.parametrize("k_star", [0.0, -1.8, math.nan, math.inf])
def test_tau_refuses_a_bad_gain(k_star):
    """Bad input: k* must be a finite gain > 0 V/cm."""
    with pytest.raises(ValueError, match="k_star"):
        tau_from_k_star(k_star, -57.4245, ACT)


@pytest.mark.parametrize("f_star", [-235.62, -300.0])
def test_tau_refuses_a_load_without_push_margin(f_star):
    """Bad input: an operating point with p_s a_1 + f* <= 0 has no τ (LoadMarginFault)."""
    with pytest.raises(LoadMarginFault, match="margin"):
        tau_from_k_star(1.8, f_star, ACT)


@given(st.lists(st.tuples(*[st.floats(-230.0, 145.0)] * 6), min_size=1, max_size=5),
       st.lists(st.tuples(*[st.floats(-5.0, 5.0)] * 6), min_size=5, max_size=5), st.floats(0.05, 1.0))
@settings(max_examples=60, deadline=None)
def test_computed_force_gain_batched_equals_single(forces, errors, tau):
    """Property: gains for (N, 6) forces and errors (the general array path) equal the gains of
    each row (the per-link float path of the control cycle)."""
    f = np.array(forces)
    e = np.array(errors[:len(forces)])
    batch = computed_force_gain(tau, f, e, ACT)
    assert batch.shape == f.shape
    for k in range(len(f)):
        np.testing.assert_allclose(batch[k], computed_force_gain(tau, f[k], e[k], ACT), rtol=1e-15)
    np.testing.assert_allclose(computed_force_gain(tau, f[0], 1.0, ACT), computed_force_gain(tau, f[0], np.ones(6), ACT))


def test_computed_force_gain_batched_zero_margin_is_a_fault():
    """Bad input: a zero margin in a batch of forces is a LoadMarginFault too."""
    f = np.full((3, 6), -50.0)
    f[1, 3] = -ACT.push_capacity
    with pytest.raises(LoadMarginFault, match=r"sample \(1,\), link 4") as info:
        computed_force_gain(0.2, f, np.ones((3, 6)), ACT)
    assert info.value.link == 4
