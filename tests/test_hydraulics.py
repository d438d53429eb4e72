"""The hydraulic link model (43)/(44) and its load margins (docs/SPEC.md section 9).

Sources: "paper" (Hsu & Fong 2001, Table 1 and eq. (50)), "SPEC" (docs/SPEC.md), "closed form", "property".
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.config import ActuatorConfig, load_config
from control_core.control.gains import computed_force_gain, control_signal
from control_core.errors import LoadMarginFault
from control_core.model.hydraulics import check_margins, link_velocity, load_margins, max_link_speeds

ACT = load_config().actuator
A = math.sqrt(19.635 ** 3 + 12.584 ** 3)  # sqrt(a_1³ + a_2³), cm³, Table 1


def test_paper_push_and_pull_capacities():
    """Paper, eq. (50) with Table 1: p_s·a_1 = 235.62 kgf and p_s·a_2 = 151.01 kgf (the load margins at f = 0)."""
    assert ACT.push_capacity == pytest.approx(235.62, abs=5e-3)
    assert ACT.pull_capacity == pytest.approx(151.01, abs=5e-3)
    push, pull = load_margins(np.zeros(6), ACT)
    np.testing.assert_allclose(push, 235.62, atol=5e-3)
    np.testing.assert_allclose(pull, 151.01, atol=5e-3)
    assert ACT.area_factor == pytest.approx(A, rel=1e-15)


def test_load_margins_move_with_the_force():
    """docs/SPEC.md section 9: push margin p_s a_1 + f, pull margin p_s a_2 − f (f < 0 in compression)."""
    f = np.array([-57.4245, -127.81, 8.13, 0.0, -235.62, 151.008])
    push, pull = load_margins(f, ACT)
    np.testing.assert_allclose(push, 235.62 + f, atol=1e-12)
    np.testing.assert_allclose(pull, 151.008 - f, atol=1e-12)


def test_link_velocity_closed_form():
    """Closed form of (43)/(44): ξ̇ = c_w sqrt(margin)/sqrt(a_1³+a_2³)·u, push margin for u >= 0,
    pull margin for u < 0."""
    f = np.array([-57.4245, -57.4245, -100.0, 20.0, 0.0, 0.0])
    u = np.array([1.0, -1.0, 2.5, -3.0, 0.0, 10.0])
    expected = np.array([
        25 * math.sqrt(235.62 - 57.4245) / A * 1.0,
        25 * math.sqrt(151.008 + 57.4245) / A * -1.0,
        25 * math.sqrt(235.62 - 100.0) / A * 2.5,
        25 * math.sqrt(151.008 - 20.0) / A * -3.0,
        0.0,
        25 * math.sqrt(235.62) / A * 10.0,
    ])
    np.testing.assert_allclose(link_velocity(u, f, ACT), expected, rtol=1e-13)


def test_compression_helps_retraction_and_slows_extension():
    """Closed form: for the same |u| a compressed link (f < 0) extends slower than it retracts."""
    f = np.full(6, -57.4245)
    up = link_velocity(np.full(6, 1.0), f, ACT)
    down = link_velocity(np.full(6, -1.0), f, ACT)
    assert np.all(up > 0) and np.all(down < 0) and np.all(up < -down)


def test_per_link_valve_constants():
    """docs/SPEC.md section 12 (per-link spread): c_w may be given per link; ξ̇ scales with it."""
    f = np.full(6, -50.0)
    u = np.full(6, 2.0)
    cw = 25.0 * np.array([0.95, 1.0, 1.05, 0.97, 1.02, 1.0])
    np.testing.assert_allclose(link_velocity(u, f, ACT, c_w=cw), link_velocity(u, f, ACT) * cw / 25.0, rtol=1e-14)


@given(tau=st.floats(0.02, 2.0),
       f=st.lists(st.floats(-235.0, 150.0), min_size=6, max_size=6),
       r=st.lists(st.floats(-5.0, 55.0), min_size=6, max_size=6),
       xi=st.lists(st.floats(-5.0, 55.0), min_size=6, max_size=6))
@settings(max_examples=300, deadline=None)
def test_computed_force_gain_linearises_the_link(tau, f, r, xi):
    """Property (docs/SPEC.md section 10, eq. (47)): with the model (43)/(44), the gain (46) gives
    exactly ξ̇ = (r − ξ)/τ for push and pull and any load with positive margin."""
    f, r, xi = np.array(f), np.array(r), np.array(xi)
    k = computed_force_gain(tau, f, r - xi, ACT)
    u = control_signal(k, r, xi)
    np.testing.assert_allclose(link_velocity(u, f, ACT), (r - xi) / tau, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("link", range(6))
def test_zero_push_margin_is_a_fault_naming_the_link(link):
    """Bad input: p_s a_1 + f = 0 exactly: pushing is a LoadMarginFault naming the link, never a NaN."""
    f = np.full(6, -50.0)
    f[link] = -ACT.push_capacity
    assert load_margins(f, ACT)[0][link] == 0.0
    u = np.full(6, 1.0)
    with pytest.raises(LoadMarginFault, match=rf"link {link + 1} cannot push") as info:
        link_velocity(u, f, ACT)
    assert info.value.link == link + 1 and info.value.margin == 0.0
    with pytest.raises(LoadMarginFault, match=rf"link {link + 1} cannot push") as info:
        check_margins(f, ACT)
    assert info.value.link == link + 1
    with pytest.raises(LoadMarginFault, match=rf"link {link + 1}") as info:
        computed_force_gain(0.1629, f, np.full(6, 0.5), ACT)
    assert info.value.link == link + 1


@pytest.mark.parametrize("link", range(6))
def test_zero_pull_margin_is_a_fault_naming_the_link(link):
    """Bad input: p_s a_2 − f = 0 exactly: pulling is a LoadMarginFault naming the link."""
    f = np.full(6, -50.0)
    f[link] = ACT.pull_capacity
    u = np.full(6, -1.0)
    with pytest.raises(LoadMarginFault, match=rf"link {link + 1} cannot pull") as info:
        link_velocity(u, f, ACT)
    assert info.value.link == link + 1 and info.value.margin == 0.0
    with pytest.raises(LoadMarginFault, match=rf"link {link + 1} cannot pull") as info:
        check_margins(f, ACT)
    assert info.value.link == link + 1
    with pytest.raises(LoadMarginFault, match=rf"link {link + 1}") as info:
        computed_force_gain(0.1629, f, np.full(6, -0.5), ACT)
    assert info.value.link == link + 1


def test_margin_only_matters_in_the_direction_asked():
    """docs/SPEC.md section 9: a link that cannot push may still pull (and the other way round)."""
    f = np.full(6, -50.0)
    f[2] = -ACT.push_capacity  # no push margin on link 3
    u = np.full(6, -1.0)
    v = link_velocity(u, f, ACT)
    assert np.all(np.isfinite(v)) and np.all(v < 0)
    k = computed_force_gain(0.2, f, np.full(6, -1.0), ACT)
    assert np.all(np.isfinite(k)) and np.all(k > 0)


def test_negative_margin_is_a_fault_not_a_nan():
    """Bad input: a load beyond the capacity (margin < 0) is a fault carrying the margin."""
    f = np.full(6, -50.0)
    f[4] = -300.0
    with pytest.raises(LoadMarginFault) as info:
        link_velocity(np.ones(6), f, ACT)
    assert info.value.link == 5 and info.value.margin == pytest.approx(235.62 - 300.0, abs=1e-9)


def test_nan_force_is_a_fault_not_a_nan_velocity():
    """Bad input: a NaN force has no positive margin: a LoadMarginFault, never a NaN reaching a valve."""
    f = np.full(6, -50.0)
    f[1] = math.nan
    with pytest.raises(LoadMarginFault, match="link 2"):
        computed_force_gain(0.2, f, np.ones(6), ACT)
    with pytest.raises(LoadMarginFault, match="link 2"):
        check_margins(f, ACT)
    for u in (np.ones(6), -np.ones(6)):
        with pytest.raises(LoadMarginFault, match="link 2"):
            link_velocity(u, f, ACT)


def test_batched_margins_name_sample_and_link():
    """Bad input: for forces shape (N, 6) the fault names the sample and the link; velocities
    keep the shape of u."""
    f = np.full((4, 6), -50.0)
    u = np.ones((4, 6))
    assert link_velocity(u, f, ACT).shape == (4, 6)
    check_margins(f, ACT)
    f[2, 4] = 200.0  # cannot pull
    link_velocity(u, f, ACT)  # pushing is fine
    with pytest.raises(LoadMarginFault, match=r"sample \(2,\), link 5 cannot pull") as info:
        link_velocity(-u, f, ACT)
    assert info.value.link == 5
    with pytest.raises(LoadMarginFault, match=r"sample \(2,\), link 5 cannot pull"):
        check_margins(f, ACT)


def test_check_margins_passes_for_the_paper_loads():
    """Paper, Experiment 1: the unbalanced forces at z = 80 (largest −127.8 kgf) leave positive margins."""
    check_margins(np.array([-112.45, -23.72, -67.95, -20.74, 8.13, -127.81]), ACT)


def test_max_link_speeds_closed_form():
    """Closed form: the fastest speeds at ±u_max = 10 V are c_w·10·sqrt(margin)/sqrt(a_1³+a_2³);
    zero when a margin is not positive."""
    f = np.array([-57.4245, 0.0, -235.62, 151.008, -300.0, 200.0])
    ext, ret = max_link_speeds(f, ACT)
    push = np.clip(235.62 + f, 0, None)
    pull = np.clip(151.008 - f, 0, None)
    np.testing.assert_allclose(ext, 250 * np.sqrt(push) / A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ret, 250 * np.sqrt(pull) / A, rtol=1e-12, atol=1e-12)
    assert ext[2] == 0.0 and ret[3] == 0.0 and ext[4] == 0.0 and ret[5] == 0.0
    assert np.all(ext >= 0) and np.all(ret >= 0)


def test_capacities_follow_the_configuration():
    """Property: other areas or supply pressure change the margins as p_s·a."""
    act = ActuatorConfig(a1_cm2=10.0, a2_cm2=5.0, p_s_kgf_cm2=100.0)
    push, pull = load_margins(np.array([-100.0]), act)
    assert push[0] == 900.0 and pull[0] == 600.0
