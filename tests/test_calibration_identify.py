"""The standard excitation and the identification of the link model (docs/SPEC.md section 12b)
on a link-by-link closed loop with hidden values (tests/support/link_loop.py): the
recovery targets (c⁺, c⁻, p_s ±5 %, d ±20 % or 0.05 V, u0 ±0.03 V, validation fit ≥ 85 %),
undetermined values never confident, and the refusals of data that cannot identify anything."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.calibration.excitation import (MAX_DURATION_S, ExcitationRefused, build_excitation,
                                                 motion_limit_violations, standard_excitation)
from control_core.calibration.identify import IdentificationRefused, RunLog, identify, read_log
from control_core.calibration.loads import forces_from_lengths
from control_core.config import load_config
from control_core.model.geometry import StaticsModel
from control_core.model.kinematics import Geometry, inverse_kinematics_batch
from control_core.model.statics import Payload, PointMass, static_forces_batch
from control_core.planning.trajectory import Trajectory
from support.hidden_plant import TARGETS
from support.link_loop import hidden_model, run_closed_loop

CFG = load_config()
GEOM = Geometry.from_config(CFG)


@pytest.fixture(scope="module")
def excitation():
    return standard_excitation(CFG, GEOM, None)


def test_standard_excitation_passes_the_check_within_150_s(excitation):
    assert excitation.report["ok"], excitation.report["violations"][:3]
    assert excitation.scale == 1.0
    assert excitation.trajectory.duration <= MAX_DURATION_S
    assert motion_limit_violations(CFG, excitation.trajectory) == []
    z = np.ptp(excitation.trajectory.poses[:, 2])
    assert z >= 15.9        # heave ramps over ±8 cm at full scale
    tilts = np.degrees(np.abs(excitation.trajectory.poses[:, 3:5])).max()
    assert tilts >= 9.9     # the loadings' ±10° tilts


def test_the_loadings_vary_every_links_static_force_in_both_directions(excitation):
    """docs/SPEC.md 12b, "What the data can tell apart": p_s and F_c are told apart by how the
    speed changes with the static force f in each direction, so every link must extend and
    retract under forces spread over a wide range (the bare platform: at least 80 kgf, against
    radicands near 150-230 kgf), at two speeds or more (b|ξ̇| apart from F_c)."""
    dt = 0.01
    times, poses = excitation.trajectory.sampled(dt)
    f = static_forces_batch(StaticsModel.build(CFG, GEOM, Payload()), poses).f_p
    r = excitation.trajectory.reference_displacements(GEOM, CFG, dt)[1]
    speed = np.gradient(r, dt, axis=0)
    for i in range(6):
        for moving in (speed[:, i] > 1.0, speed[:, i] < -1.0):
            assert np.ptp(f[moving, i]) >= 80.0, (i, np.ptp(f[moving, i]))
            fast, slow = np.abs(speed[moving, i]) > 5.0, np.abs(speed[moving, i]) < 4.0
            assert fast.sum() * dt >= 5.0 and slow.sum() * dt >= 5.0, i


def test_forces_from_lengths_are_the_static_forces_at_the_pose_of_the_lengths(excitation):
    """Closed form round trip: lengths by IK (7) of known poses, then FK and (31) give back the
    static forces at those poses; a row FK cannot solve keeps the pose before it."""
    payload = Payload((PointMass(weight_kgf=80.0, position_cm=(10.0, -5.0, 20.0)),))
    times, poses = excitation.trajectory.sampled(0.5)
    xi = inverse_kinematics_batch(GEOM, poses) - CFG.links.retracted_length_cm
    xi[7] = [500.0, 0.0, 0.0, 0.0, 0.0, 0.0]                  # a corrupt row: no pose has these lengths
    log = RunLog("r", times, xi, np.zeros_like(xi), np.full_like(xi, -99.0))
    out = forces_from_lengths(CFG, GEOM, payload, log)
    model = StaticsModel.build(CFG, GEOM, payload)
    want = static_forces_batch(model, poses).f_p
    keep = np.arange(len(times)) != 7
    assert np.max(np.abs(out.f[keep] - want[keep])) < 1e-4      # FK to 1e-6 cm
    assert np.allclose(out.f[7], want[6], atol=1e-4)
    assert np.array_equal(out.xi, log.xi) and np.array_equal(out.u, log.u)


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


def _recovery(document, plant) -> dict:
    """Each targeted value's worst link against the true ones: ratio of |error| to its target."""
    true = plant.values()
    out = {}
    for name, (rel, absolute) in TARGETS.items():
        est = [document.shared[name]] if name == "p_s_kgf_cm2" else [link[name] for link in document.links]
        values = np.atleast_1d(true[name])
        ratio = [abs(e.value - v) / max(rel * abs(v), absolute) for e, v in zip(est, values)]
        out[name] = (max(ratio), all(e.determined for e in est), [e.value for e in est], values.tolist())
    return out


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 3])
def test_excitation_and_identification_recover_hidden_values(excitation, seed):
    """The recovery targets on a plant drawn in its ranges (c± ±15 %, F_c 10-30 kgf, d 0.2-0.5 V,
    |u0| <= 0.1 V, p_s 10.5-12): c⁺, c⁻ and p_s within 5 %, F_c within 20 % or 3 kgf, d within
    20 % or 0.05 V, u0 within 0.03 V, each determined (docs/SPEC.md 12b: the loadings tell p_s
    from F_c); every link's validation fit >= 85 %. (Two seeds here; the five-seed sweep and the
    hardware path are bench/bench_identify.py.)"""
    plant = hidden_model(CFG, seed)
    log = read_log(run_closed_loop(CFG, GEOM, excitation.trajectory, plant, seed=seed), f"seed{seed}")
    result = identify([log], CFG.actuator, f"cal-{seed}")
    assert min(result.fit_pct) >= 85.0, result.fit_pct
    for name, (ratio, determined, got, want) in _recovery(result.document, plant).items():
        assert determined, (name, got, result.notes)
        assert ratio <= 1.0, (name, ratio, got, want)
    for link in result.document.links:
        fc = link["coulomb_friction_kgf"]
        assert fc.ci95[0] <= fc.value <= fc.ci95[1]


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
