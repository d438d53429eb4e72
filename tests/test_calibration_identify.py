"""The standard excitation and the identification of the link model (docs/SPEC.md section 12b)
on a link-by-link closed loop with hidden values (tests/support/link_loop.py): the issue's
recovery targets (c⁺, c⁻, p_s ±5 %, d ±20 % or 0.05 V, u0 ±0.03 V, validation fit ≥ 85 %),
undetermined values never confident, and the refusals of data that cannot identify anything."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.calibration.excitation import (MAX_DURATION_S, ExcitationRefused, build_excitation,
                                                 motion_limit_violations, standard_excitation)
from control_core.calibration.identify import IdentificationRefused, identify, read_log
from control_core.config import load_config
from control_core.model.kinematics import Geometry
from control_core.model.statics import Payload, PointMass
from control_core.planning.trajectory import Trajectory
from support.hidden_plant import speed_ratios
from support.link_loop import hidden_model, run_closed_loop

CFG = load_config()
GEOM = Geometry.from_config(CFG)


@pytest.fixture(scope="module")
def excitation():
    return standard_excitation(CFG, GEOM, None)


def test_standard_excitation_passes_the_check_within_150_s(excitation):
    assert excitation.report["ok"], excitation.report["violations"][:3]
    assert excitation.trajectory.duration <= MAX_DURATION_S
    assert motion_limit_violations(CFG, excitation.trajectory) == []
    z = np.ptp(excitation.trajectory.poses[:, 2])
    assert z >= 20.0        # heave ramps over ±12 cm at full scale
    tilts = np.degrees(np.abs(excitation.trajectory.poses[:, 3:5])).max()
    assert tilts >= 7.9     # the loadings' ±8° tilts


def test_excitation_scale_is_validated():
    for bad in (0.0, -1.0, 1.5, math.nan):
        with pytest.raises(ValueError, match="excitation scale"):
            build_excitation(CFG, bad)


def test_a_payload_the_check_refuses_refuses_the_excitation_with_the_report():
    heavy = Payload((PointMass(weight_kgf=1500.0, position_cm=(50.0, 0.0, -10.0)),))
    with pytest.raises(ExcitationRefused) as err:
        standard_excitation(CFG, GEOM, heavy)
    assert not err.value.report["ok"] and err.value.report["violations"]
    assert "safety check" in str(err.value)


def test_read_log_names_a_missing_column():
    with pytest.raises(IdentificationRefused, match=r"run r7: the log has no column xi3"):
        read_log("t,xi1,xi2\n0,1,2\n", "r7")


def test_logs_where_nothing_moved_are_refused():
    text = "t," + ",".join(f"xi{i}" for i in range(1, 7)) + "," + ",".join(f"u{i}" for i in range(1, 7)) \
        + "," + ",".join(f"f{i}" for i in range(1, 7)) + "\n"
    text += "\n".join(",".join([f"{k * 0.01:.2f}"] + ["99.68"] * 6 + ["0"] * 6 + ["-100"] * 6) for k in range(3000))
    with pytest.raises(IdentificationRefused, match="no link moved"):
        identify([read_log(text, "still")], CFG.actuator, "cal-still")


def _relative(a, b):
    return abs(a - b) / abs(b)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_excitation_and_identification_recover_hidden_values(excitation, seed):
    """Issue targets on a plant drawn in the issue's ranges (c± ±15 %, F_c 10-30 kgf, d 0.2-0.5 V,
    |u0| <= 0.1 V, p_s 10.5-12): each link's speed both ways within 5 % (c± with p_s and F_c,
    what the data determines: docs/SPEC.md 12b), c± themselves within 5 % when p_s and F_c are
    determined, d within 20 % or 0.05 V, u0 within 0.03 V, p_s within 5 % or undetermined, every
    link's validation fit >= 85 %; F_c within its target or undetermined with its interval."""
    plant = hidden_model(CFG, seed)
    log = read_log(run_closed_loop(CFG, GEOM, excitation.trajectory, plant, seed=seed), f"seed{seed}")
    result = identify([log], CFG.actuator, f"cal-{seed}")
    doc, true = result.document, plant.values()
    assert min(result.fit_pct) >= 85.0, result.fit_pct
    p_s = doc.shared["p_s_kgf_cm2"]
    assert _relative(p_s.value, true["p_s_kgf_cm2"]) <= 0.05 or not p_s.determined
    ratios = speed_ratios(doc.model(CFG.actuator), plant)
    assert np.all(np.abs(ratios - 1) <= 0.05), ratios
    for i, link in enumerate(doc.links):
        for name in ("c_w_push", "c_w_pull"):
            assert link[name].determined, (i, name)
            if p_s.determined and link["coulomb_friction_kgf"].determined:
                assert _relative(link[name].value, true[name][i]) <= 0.05, (i, name)
        d = link["deadband_v"]
        assert d.determined and abs(d.value - true["deadband_v"][i]) <= max(0.2 * true["deadband_v"][i], 0.05)
        u0 = link["null_offset_v"]
        assert u0.determined and abs(u0.value - true["null_offset_v"][i]) <= 0.03
        fc = link["coulomb_friction_kgf"]
        if fc.determined:
            assert abs(fc.value - true["coulomb_friction_kgf"][i]) <= max(0.2 * true["coulomb_friction_kgf"][i], 3.0)
        else:
            assert fc.ci95[1] - fc.ci95[0] > 8.0           # undetermined: a wide interval, not a number
        assert fc.ci95[0] <= true["coulomb_friction_kgf"][i] <= fc.ci95[1]


def _extend_only(cfg):
    """Experiment 1's shape: the platform rises and stays (every link extends, none retracts)."""
    z0 = cfg.motion.neutral_pose[2]
    t = np.array([0.0, 1.0, 5.0, 12.0])
    poses = np.zeros((4, 6))
    poses[:, 2] = [z0 - 10.0, z0 - 10.0, z0 + 10.0, z0 + 10.0]
    return Trajectory("extend only", t, poses)


@pytest.mark.slow
def test_extension_only_data_leaves_the_pull_side_undetermined():
    """A run that only extends the links: no c⁻ (undetermined, its interval the whole bound) and
    the values that need the pull side (p_s, F_c) never confident."""
    plant = hidden_model(CFG, 11)
    log = read_log(run_closed_loop(CFG, GEOM, _extend_only(CFG), plant, seed=11), "extend")
    result = identify([log], CFG.actuator, "cal-extend")
    for i, link in enumerate(result.document.links):
        assert not link["c_w_pull"].determined
        lo, hi = link["c_w_pull"].ci95
        assert hi / lo >= 5.0
        assert not link["coulomb_friction_kgf"].determined
    assert any("c_w_pull" in note and "retract" in note for note in result.notes)
    model = result.document.model(CFG.actuator)
    assert np.allclose(model.c_pull, CFG.actuator.c_w)      # undetermined values are never used
