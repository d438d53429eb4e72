"""The calibration in use, on plants whose hydraulics differ from Table 1 the way real ones do
(tests/support/hidden_plant.py: valve constants ±15 % push and pull, Coulomb friction 10-30 kgf,
deadband 0.2-0.5 V, null offset ±0.1 V, supply pressure 10.5-12 kgf/cm², drawn from a seed).

Sources: docs/SPEC.md section 12b (the link model and the calibrated gain); the paper's
Experiment 1 (eq. (48), the spread max_t (max_i ξ_i − min_i ξ_i) as its figure of merit, SPEC
section 10); the closed forms of (46) and (49) with the calibrated values.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from control_core.config import load_config
from control_core.control.gains import (calibrated_computed_force_gain, calibrated_feedforward_voltage,
                                        calibrated_tau, computed_force_gain, tau_from_k_star)
from control_core.control.laws import build_controller
from control_core.errors import LoadMarginFault
from control_core.hardware.registry import build_driver
from control_core.model.kinematics import Geometry
from control_core.model.link_model import LinkModel
from control_core.model.statics import unbalanced_payload
from control_core.paper_experiments import analyse, run_controller, run_experiment
from control_core.planning.trajectory import preset
from control_core.runtime.loop import default_tau
from control_core.safety.offline import check_trajectory
from support.hidden_plant import hidden_model, hidden_sim_driver, true_document

CFG = load_config(None)
GEOM = Geometry.from_config(CFG)
ACT = CFG.actuator
SEEDS = (1, 2, 3, 4, 5)


# -- the calibrated gain and τ against their closed forms ----------------------------------------

def test_with_the_nominal_model_the_calibrated_gain_is_46_and_tau_is_49():
    nominal = LinkModel.nominal(ACT)
    f = np.array([-150.0, -100.0, 0.0, 80.0, -180.0, -20.0])
    e = np.array([1.0, -1.0, 0.5, -0.2, 2.0, -3.0])
    np.testing.assert_allclose(calibrated_computed_force_gain(0.2, f, e, nominal), computed_force_gain(0.2, f, e, ACT),
                               rtol=1e-12)
    assert calibrated_tau(1.8, np.full(6, -120.0), nominal) == pytest.approx(tau_from_k_star(1.8, -120.0, ACT), rel=1e-12)


def test_the_calibrated_gain_uses_each_links_push_pull_constant_supply_and_friction():
    m = hidden_model(CFG, 3)
    f = np.array([-150.0, -100.0, 0.0, 80.0, -180.0, -20.0])
    e = np.array([1.0, -1.0, 0.5, -0.2, 2.0, -3.0])
    k = calibrated_computed_force_gain(0.25, f, e, m)
    s = np.sqrt(ACT.a1_cm2 ** 3 + ACT.a2_cm2 ** 3)
    for i in range(6):   # (46) of section 12b written out per link
        if e[i] >= 0:
            want = s / (0.25 * m.c_push[i] * np.sqrt(m.p_s * ACT.a1_cm2 + f[i] - m.coulomb_kgf[i]))
        else:
            want = s / (0.25 * m.c_pull[i] * np.sqrt(m.p_s * ACT.a2_cm2 - f[i] - m.coulomb_kgf[i]))
        assert k[i] == pytest.approx(want, rel=1e-12)
    # τ of (49): the largest τ_i, each with that link's push constant and friction
    f_star = np.full(6, -120.0)
    taus = s / (1.8 * m.c_push * np.sqrt(m.p_s * ACT.a1_cm2 + f_star - m.coulomb_kgf))
    assert calibrated_tau(1.8, f_star, m) == pytest.approx(float(taus.max()), rel=1e-12)


def test_the_law_compensates_offset_and_deadband_so_the_valve_sees_k_e():
    m = hidden_model(CFG, 2)
    law = build_controller("computed_force", CFG, 0.01, tau=0.2, model=m)
    w = np.array([0.8, -0.4, 0.0, 2.0, -3.0, 1e-3])
    np.testing.assert_allclose(m.deadband(law.output(w)), w, atol=1e-12)
    assert build_controller("constant", CFG, 0.01, model=m).output(w) is w   # the paper's model-free law


def test_the_feedforward_spool_gives_the_reference_speed_through_the_calibrated_valve():
    m = hidden_model(CFG, 4)
    f = np.array([-150.0, -100.0, -50.0, 80.0, -180.0, -20.0])
    rdot = np.array([5.0, -3.0, 0.0, 1.0, -8.0, 12.0])
    v = calibrated_feedforward_voltage(f, rdot, m)
    xi_dot, _ = m.speed(v, f)
    np.testing.assert_allclose(xi_dot, rdot, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("f_bad,e", [(np.array([-2000.0] + [0.0] * 5), np.ones(6)),
                                      (np.array([0.0, 0.0, 2000.0, 0.0, 0.0, 0.0]), -np.ones(6))])
def test_no_gain_where_the_margin_with_friction_is_gone(f_bad, e):
    m = hidden_model(CFG, 1)
    with pytest.raises(LoadMarginFault, match="load margin with friction"):
        calibrated_computed_force_gain(0.2, f_bad, e, m)
    with pytest.raises(LoadMarginFault):
        calibrated_computed_force_gain(0.2, np.full(6, np.nan), e, m)


# -- the off-line check with the calibration in force ---------------------------------------------

def test_the_check_uses_the_calibrated_margins_and_valve_speeds():
    """Slower platforms (valve constants at 60 % and 30 %, 40 kgf friction, 10.5 kgf/cm²):
    Experiment 1's heave uses more of the valves' speed than Table 1 says, and at 30 % more than
    they give."""
    traj = preset("experiment1")
    payload = unbalanced_payload(GEOM)

    def slow(k: float) -> LinkModel:
        return LinkModel.from_values(ACT, {"c_w_push": k * ACT.c_w, "c_w_pull": k * ACT.c_w,
                                           "coulomb_friction_kgf": 40.0, "p_s_kgf_cm2": 10.5})

    nominal = check_trajectory(CFG, GEOM, traj, payload, dt=0.01)
    slower = check_trajectory(CFG, GEOM, traj, payload, dt=0.01, link_model=slow(0.6))
    slowest = check_trajectory(CFG, GEOM, traj, payload, dt=0.01, link_model=slow(0.3))
    assert nominal.ok and slower.ok
    assert not slowest.ok and {v["kind"] for v in slowest.violations} == {"speed"}
    # the margins reported are those with friction and the calibrated supply pressure
    push_nom, push_cal = nominal.summary["push_margin_min_kgf"], slower.summary["push_margin_min_kgf"]
    assert push_cal == pytest.approx(push_nom - (12.0 - 10.5) * ACT.a1_cm2 - 40.0, abs=1e-6)
    # the valves' speed is c·u·sqrt(margin)/S: less c and less margin, more of it used; exactly
    # twice as much with half the valve constant (no viscous friction in these models)
    assert slower.summary["speed_use_max"] > nominal.summary["speed_use_max"] / 0.6
    assert slowest.summary["speed_use_max"] == pytest.approx(2.0 * slower.summary["speed_use_max"], rel=1e-9)


def test_the_feedforward_demand_includes_the_offset_and_deadband():
    traj = preset("experiment1")
    payload = unbalanced_payload(GEOM)
    near = LinkModel.from_values(ACT, {"deadband_v": 0.5, "null_offset_v": 0.1})
    base = check_trajectory(CFG, GEOM, traj, payload, dt=0.01, feedforward=True)
    assert base.ok
    assert check_trajectory(CFG, GEOM, traj, payload, dt=0.01, feedforward=True, link_model=near).ok
    # a deadband that eats nearly all of the valve's range: the demand saturates it
    wide = LinkModel.from_values(ACT, {"deadband_v": 9.0})
    report = check_trajectory(CFG, GEOM, traj, payload, dt=0.01, feedforward=True, link_model=wide)
    assert "valve" in {v["kind"] for v in report.violations}


# -- Experiment 1 on hidden plants ----------------------------------------------------------------

def _spreads(seed: int) -> dict[str, float]:
    traj = preset("experiment1")
    payload = unbalanced_payload(GEOM)
    model = hidden_model(CFG, seed)
    out = {}
    for name, controller, lm in (("constant", "constant", None), ("nominal", "computed_force", None),
                                 ("calibrated", "computed_force", model)):
        driver = hidden_sim_driver(CFG, seed, payload=payload, initial_pose=traj.pose_at(0.0))
        tau = default_tau(CFG, GEOM, traj, payload, lm) if controller == "computed_force" else None
        run = run_controller(CFG, traj, payload, controller, "realistic", driver=driver, tau=tau, link_model=lm,
                             calibration_id=None if lm is None else f"true-{seed}")
        assert run.status == "done", (name, run.halt_reason)
        out[name] = analyse(CFG, GEOM, traj, run, tau or 1.0)["spread_max_cm"]
    return out


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_experiment1_spread_with_the_true_values_in_force(seed):
    """The calibration's claim: with the calibration active, the computed-force spread is at most half
    the nominal gain's and a fifth of the constant gain's, on the same plant."""
    s = _spreads(seed)
    assert s["calibrated"] <= 0.5 * s["nominal"], s
    assert s["calibrated"] <= 0.2 * s["constant"], s
    assert s["nominal"] < s["constant"], s   # the paper's ordering holds on these plants too


@pytest.mark.slow
@pytest.mark.parametrize("seed", (1, 4))
def test_the_calibrated_simulator_predicts_the_plants_constant_gain_spread(seed, tmp_path):
    """sim:calibrated?file= with the plant's values (its own sensor noise: another seed) gives
    the hidden plant's constant-gain spread within 25 % or 0.1 cm."""
    traj = preset("experiment1")
    payload = unbalanced_payload(GEOM)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(true_document(CFG, seed)))
    spreads = []
    for driver in (hidden_sim_driver(CFG, seed, payload=payload, initial_pose=traj.pose_at(0.0)),
                   build_driver(f"sim:calibrated?file={path}&seed={seed + 100}", CFG, payload=payload,
                                initial_pose=traj.pose_at(0.0))):
        run = run_controller(CFG, traj, payload, "constant", "realistic", driver=driver)
        spreads.append(analyse(CFG, GEOM, traj, run, 1.0)["spread_max_cm"])
    plant, predicted = spreads
    assert abs(predicted - plant) <= max(0.25 * plant, 0.1), spreads


@pytest.mark.slow
def test_experiment_on_the_calibrated_plant_with_its_calibration_in_force(tmp_path):
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(true_document(CFG, 2, "cal-two")))
    result = run_experiment(CFG, 1, plant="calibrated", seed=7, calibration=str(path))
    report = result.report
    assert report["calibration"] == "cal-two" and report["plant"] == "calibrated"
    assert report["tau_s"] == pytest.approx(default_tau(CFG, GEOM, preset("experiment1"), unbalanced_payload(GEOM),
                                                        hidden_model(CFG, 2)))
    c = report["controllers"]
    assert c["computed_force"]["status"] == "done" and c["constant"]["status"] == "done"
    assert c["computed_force"]["spread_max_cm"] <= 0.2 * c["constant"]["spread_max_cm"]
