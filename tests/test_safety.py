"""The off-line safety check (control_core.safety.offline): cond(D), lengths, load margins, speeds."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.config import config_from_dict, load_config
from control_core.model.hydraulics import max_link_speeds
from control_core.model.kinematics import Geometry, inverse_kinematics
from control_core.safety.offline import (
    COND_REFINE, MAX_REPORT_SAMPLES, MAX_VIOLATIONS, SafetyCheckError, check_trajectory, cond_2norm,
    force_systems,
)
from control_core.model.statics import (
    COND_SOLVE_LIMIT, Payload, PointMass, StaticsModel, balanced_payload, force_system, static_forces,
    unbalanced_payload,
)
from control_core.planning.trajectory import Trajectory, parse_document, preset

CFG = load_config()
GEOM = Geometry.from_config(CFG)
UNBALANCED = unbalanced_payload(GEOM)
# Horizontal distance |B_i − P_i| at zero rotation, equal for all six links by symmetry (Table 1).
D_HORIZONTAL = float(np.hypot(*(GEOM.B[0, :2] - GEOM.P[0, :2])))


def ramp(points, name="ramp") -> Trajectory:
    """Trajectory through (t, x, y, z, alpha, beta, gamma) points, angles in degrees."""
    return parse_document({"name": name, "samples": [
        dict(zip(("t", "x", "y", "z", "alpha", "beta", "gamma"), map(float, p))) for p in points]})


def kinds(report, kind):
    return [v for v in report.violations if v["kind"] == kind]


# ---- the paper's experiments pass ---------------------------------------------------------------

def test_experiment1_with_unbalanced_payload_passes():
    """Paper, Experiment 1 (48) with 150 kgf at P_1: passes; its start is fully retracted, 74.6751 cm,
    inside [74.68, 124.68] cm thanks to the 0.01 cm tolerance (docs/SPEC.md section 2)."""
    report = check_trajectory(CFG, GEOM, preset("experiment1"), UNBALANCED)
    assert report.ok, report.violations
    assert report.violations == () and report.violation_count == 0
    assert report.checked_periods == 601
    assert report.summary["length_min_cm"] == pytest.approx(74.6751, abs=1e-4)
    assert report.summary["length_max_cm"] == pytest.approx(101.8645, abs=1e-4)
    assert 150 < report.cond_max < 300
    # Paper: link 6, not link 1, carries the largest (compressive) force.
    forces = np.array([s["forces"] for s in report.samples])
    assert np.unravel_index(np.argmin(forces), forces.shape)[1] == 5


def test_experiment1_sample_at_z80_matches_statics():
    """Reproduced values: unbalanced payload at z = 80 (t = 2.5 s of (48)):
    f = [-112.45, -23.72, -67.95, -20.74, 8.13, -127.81] kgf, cond(D) ≈ 203."""
    report = check_trajectory(CFG, GEOM, preset("experiment1"), UNBALANCED)
    s = next(s for s in report.samples if abs(s["t"] - 2.5) < 1e-9)
    np.testing.assert_allclose(s["forces"], [-112.45, -23.72, -67.95, -20.74, 8.13, -127.81], atol=0.006)
    assert s["cond"] == pytest.approx(203, abs=1)


def test_experiment1_fails_without_the_length_tolerance():
    """docs/SPEC.md section 2: with a zero tolerance the paper's own start pose (74.6751 < 74.68) would be
    a length violation of all six links at t = 0 only."""
    cfg = config_from_dict({"links": {"length_tolerance_cm": 0.0}})
    report = check_trajectory(cfg, GEOM, preset("experiment1"), UNBALANCED)
    lengths = kinds(report, "length")
    assert not report.ok and len(lengths) == 6 and len(report.violations) == 6
    assert sorted(v["link"] for v in lengths) == [1, 2, 3, 4, 5, 6]
    for v in lengths:
        assert v["t"] == 0.0 and v["value"] == pytest.approx(74.6751, abs=1e-4) and v["limit"] == 74.68


def test_experiment2_with_unbalanced_payload_passes():
    """Paper, Experiment 2 (51) with 150 kgf at P_1: passes."""
    report = check_trajectory(CFG, GEOM, preset("experiment2"), UNBALANCED)
    assert report.ok, report.violations
    assert report.checked_periods == 201


def test_balanced_hold_at_z80_gives_paper_force():
    """Paper, calibration: 150 kgf at O_P, [0 0 80 0 0 0]: f_P_ix = −57.4245 kgf on every link."""
    traj = ramp([(0, 0, 0, 80, 0, 0, 0), (1, 0, 0, 80, 0, 0, 0)])
    report = check_trajectory(CFG, GEOM, traj, balanced_payload())
    assert report.ok
    for s in report.samples:
        np.testing.assert_allclose(s["forces"], -57.4245, atol=1e-4)


# ---- the report against the core functions --------------------------------------------------

def test_samples_match_inverse_kinematics_and_statics():
    """Property: every reported sample's lengths are IK (7) and its forces are static_forces (31)."""
    traj = preset("experiment2")
    report = check_trajectory(CFG, GEOM, traj, UNBALANCED)
    model = StaticsModel.build(CFG, GEOM, UNBALANCED)
    for s in report.samples[::20]:
        q = traj.pose_at(s["t"])
        np.testing.assert_allclose(s["lengths"], inverse_kinematics(GEOM, q), rtol=1e-12)
        res = static_forces(model, q)
        np.testing.assert_allclose(s["forces"], res.f_p, rtol=1e-9, atol=1e-9)
        assert s["cond"] == pytest.approx(res.cond, rel=1e-9)


workspace = st.tuples(st.floats(-15, 15), st.floats(-15, 15), st.floats(68, 115),
                      st.floats(-0.35, 0.35), st.floats(-0.35, 0.35), st.floats(-0.35, 0.35))
payloads = st.sampled_from([Payload(), UNBALANCED, Payload((PointMass(80.0, (10.0, -5.0, 20.0)),))])


@settings(max_examples=80, deadline=None)
@given(workspace, payloads)
def test_force_systems_equal_statics(q, payload):
    """Property: the check's batched D, p and lengths equal statics.force_system and IK (to rounding)."""
    q = np.array(q)
    model = StaticsModel.build(CFG, GEOM, payload)
    lengths, D, p, h = force_systems(model, q[None])
    D_ref, p_ref = force_system(model, q)
    np.testing.assert_allclose(D[0], D_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p[0], p_ref, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(lengths[0], inverse_kinematics(GEOM, q), rtol=1e-14)
    assert np.all(h > 0)  # no link vertical: every link frame {J_i} (18) is defined


@settings(max_examples=80, deadline=None)
@given(workspace)
def test_fast_cond_equals_numpy_cond(q):
    """Property: cond_2norm (eigenvalues of DᵀD) equals np.linalg.cond (SVD) over the workspace."""
    model = StaticsModel.build(CFG, GEOM, UNBALANCED)
    _, D, _, _ = force_systems(model, np.array(q)[None])
    assert cond_2norm(D)[0] == pytest.approx(np.linalg.cond(D[0]), rel=1e-9)


def test_fast_cond_near_singularity_is_refined():
    """Closed form: near the yaw singularity (z = 40 cm, alpha → 90°) cond(D) passes COND_REFINE and
    the refined value equals np.linalg.cond; an exactly singular matrix gives inf."""
    model = StaticsModel.build(CFG, GEOM, Payload())
    alphas = np.radians([70.0, 85.0, 89.0, 89.9, 89.999])
    q = np.zeros((5, 6))
    q[:, 2], q[:, 3] = 40.0, alphas
    _, D, _, _ = force_systems(model, q)
    c = cond_2norm(D)
    np.testing.assert_allclose(c, np.linalg.cond(D), rtol=1e-9)
    assert c[-1] > COND_REFINE and np.all(np.diff(c) > 0)
    singular = np.ones((1, 6, 6))
    assert cond_2norm(singular)[0] == math.inf


# ---- violations -----------------------------------------------------------------------------------

def test_leaving_the_length_range_upwards():
    """Closed form: at zero rotation l_i = sqrt(z² + d²); z from 100 to 130 cm in 3 s crosses
    124.68 + 0.01 cm at z* = sqrt(124.69² − d²); one collapsed entry per link, worst at z = 130."""
    traj = ramp([(0, 0, 0, 100, 0, 0, 0), (3, 0, 0, 130, 0, 0, 0)])
    report = check_trajectory(CFG, GEOM, traj, Payload())
    z_star = math.sqrt(124.69 ** 2 - D_HORIZONTAL ** 2)
    t_star = (z_star - 100) / 10
    entries = kinds(report, "length")
    assert not report.ok and len(entries) == 6 and report.violation_count == 6
    for v in entries:
        assert v["limit"] == pytest.approx(124.69)
        assert v["value"] == pytest.approx(math.hypot(130, D_HORIZONTAL), rel=1e-12)
        assert v["t"] == 3.0 and v["t_end"] == 3.0
        assert t_star < v["t_start"] <= t_star + 0.01 + 1e-12


def test_leaving_the_length_range_downwards():
    """Closed form: z from 80 down to 60 cm passes below 74.68 − 0.01 cm at z* = sqrt(74.67² − d²)."""
    traj = ramp([(0, 0, 0, 80, 0, 0, 0), (2, 0, 0, 60, 0, 0, 0)])
    report = check_trajectory(CFG, GEOM, traj, Payload())
    z_star = math.sqrt(74.67 ** 2 - D_HORIZONTAL ** 2)
    entries = kinds(report, "length")
    assert len(entries) == 6
    for v in entries:
        assert v["limit"] == pytest.approx(74.67) and v["value"] == pytest.approx(math.hypot(60, D_HORIZONTAL))
        assert (80 - z_star) / 10 < v["t_start"] <= (80 - z_star) / 10 + 0.01 + 1e-12


def test_consecutive_violations_collapse_per_run():
    """Property: each run of consecutive violating periods is one entry at its worst value; two
    excursions above the range give two entries per link, at the two peaks."""
    traj = ramp([(0, 0, 0, 110, 0, 0, 0), (1, 0, 0, 130, 0, 0, 0), (2, 0, 0, 110, 0, 0, 0),
                 (3, 0, 0, 130, 0, 0, 0), (4, 0, 0, 110, 0, 0, 0)])
    report = check_trajectory(CFG, GEOM, traj, Payload())
    entries = kinds(report, "length")
    assert len(entries) == 12 and report.violation_count == 12
    for link in range(1, 7):
        mine = [v for v in entries if v["link"] == link]
        assert [v["t"] for v in mine] == [1.0, 3.0]
        assert mine[0]["t_start"] < 1.0 < mine[0]["t_end"] < 2.0 < mine[1]["t_start"] < 3.0 < mine[1]["t_end"]
    assert [v["t_start"] for v in report.violations] == sorted(v["t_start"] for v in report.violations)


def test_violation_list_is_capped():
    """Documented limit: at most MAX_VIOLATIONS entries (the earliest), the rest counted."""
    points = [(0.2 * k, 0, 0, 118.0 if k % 2 == 0 else 120.5, 0, 0, 0) for k in range(201)]
    report = check_trajectory(CFG, GEOM, ramp(points), Payload())
    assert report.violation_count == 600
    assert len(report.violations) == MAX_VIOLATIONS
    assert report.violations_truncated == 600 - MAX_VIOLATIONS
    assert all(v["kind"] == "length" for v in report.violations)
    assert max(v["t_start"] for v in report.violations) < 0.2 * 40


def test_near_the_yaw_singularity():
    """Numerical search (docs/SPEC.md section 7): at z = 40 cm a yaw from 70° to 90° keeps every length in range
    but D becomes singular at 90°: a cond violation whose worst is at t = 2 s, forces null there."""
    traj = ramp([(0, 0, 0, 40, 70, 0, 0), (2, 0, 0, 40, 90, 0, 0)])
    report = check_trajectory(CFG, GEOM, traj, Payload())
    assert not kinds(report, "length")
    cond = kinds(report, "cond")
    assert len(cond) == 1 and cond[0]["link"] is None
    assert cond[0]["t"] == 2.0 and cond[0]["value"] >= COND_SOLVE_LIMIT and cond[0]["limit"] == 1000.0
    assert report.t_cond_max == 2.0 and report.cond_max >= COND_SOLVE_LIMIT
    d = report.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["samples"][-1]["forces"] == [None] * 6


def test_cond_threshold_is_the_argument():
    """Property: with cond_halt below Experiment 1's cond_max the only violation is one cond entry at
    t_cond_max; its run starts at the first period above the threshold."""
    base = check_trajectory(CFG, GEOM, preset("experiment1"), UNBALANCED)
    halt = base.cond_max - 10
    report = check_trajectory(CFG, GEOM, preset("experiment1"), UNBALANCED, cond_halt=halt)
    assert report.cond_halt == halt and not report.ok
    assert len(report.violations) == 1
    v = report.violations[0]
    assert v["kind"] == "cond" and v["value"] == base.cond_max and v["t"] == base.t_cond_max == 5.0
    first = next(s["t"] for s in base.samples if s["cond"] > halt)
    assert v["t_start"] == first and v["t_end"] == 6.0


def test_too_fast_for_the_valves():
    """Closed form: z from 65 to 95 cm in 0.5 s asks dl/dt ≈ 56 cm/s; the valves at ±10 V deliver
    c_w·10·sqrt(p_s a_1 + f)/sqrt(a_1³ + a_2³) (43), about 27-40 cm/s: a speed violation per link."""
    traj = ramp([(0, 0, 0, 65, 0, 0, 0), (0.5, 0, 0, 95, 0, 0, 0), (1.5, 0, 0, 95, 0, 0, 0)])
    report = check_trajectory(CFG, GEOM, traj, UNBALANCED)
    speed = kinds(report, "speed")
    assert len(speed) == 6 and len(report.violations) == 6
    model = StaticsModel.build(CFG, GEOM, UNBALANCED)
    for v in speed:
        i = v["link"] - 1
        t0 = v["t"]
        z0, z1 = 65 + 60 * t0, 65 + 60 * (t0 + 0.01)
        expected = (math.hypot(z1, D_HORIZONTAL) - math.hypot(z0, D_HORIZONTAL)) / 0.01
        assert v["value"] == pytest.approx(expected, rel=1e-9)
        ends = [static_forces(model, traj.pose_at(t)).f_p for t in (t0, t0 + 0.01)]
        limit = min(max_link_speeds(f, CFG.actuator)[0][i] for f in ends)
        assert v["limit"] == pytest.approx(limit, rel=1e-9) and v["value"] > v["limit"]
        assert v["t_start"] == 0.0 and v["t_end"] == 0.5


def test_speed_margin_of_the_config():
    """Property: Experiment 1 uses about 21 % of the valve speed; speed_margin 0.15 makes it fail on
    speed only, 0.25 passes."""
    report = check_trajectory(config_from_dict({"safety": {"speed_margin": 0.15}}), GEOM,
                              preset("experiment1"), UNBALANCED)
    assert not report.ok and {v["kind"] for v in report.violations} == {"speed"}
    for v in report.violations:
        assert v["value"] > v["limit"] and v["t_end"] <= 5.0
    assert check_trajectory(config_from_dict({"safety": {"speed_margin": 0.25}}), GEOM,
                            preset("experiment1"), UNBALANCED).ok


def test_heavy_payload_exceeds_push_margin():
    """Closed form (43): 2000 kgf at O_P held at z = 80 cm: each link's push margin p_s a_1 + f < 0."""
    heavy = balanced_payload(2000.0)
    traj = ramp([(0, 0, 0, 80, 0, 0, 0), (1, 0, 0, 80, 0, 0, 0)])
    report = check_trajectory(CFG, GEOM, traj, heavy)
    f = static_forces(StaticsModel.build(CFG, GEOM, heavy), traj.poses[0]).f_p
    margins = kinds(report, "load_margin")
    assert len(margins) == 6 and len(report.violations) == 6
    for v in margins:
        assert v["value"] == pytest.approx(CFG.actuator.push_capacity + f[v["link"] - 1], rel=1e-12)
        assert v["value"] < 0 and v["limit"] == 0.0 and "push" in v["detail"]
        assert v["t_start"] == 0.0 and v["t_end"] == 1.0


def test_offset_payload_exceeds_pull_margin():
    """Closed form (44): 300 kgf at [−150, 0, 0] cm in {P} puts links 1 and 6 in tension above
    p_s a_2 = 151.01 kgf (pull margin < 0) and overloads links 2 and 5 in compression."""
    offset = Payload((PointMass(300.0, (-150.0, 0.0, 0.0)),))
    traj = ramp([(0, 0, 0, 80, 0, 0, 0), (1, 0, 0, 80, 0, 0, 0)])
    report = check_trajectory(CFG, GEOM, traj, offset)
    f = static_forces(StaticsModel.build(CFG, GEOM, offset), traj.poses[0]).f_p
    pull = [v for v in kinds(report, "load_margin") if "pull" in v["detail"]]
    push = [v for v in kinds(report, "load_margin") if "push" in v["detail"]]
    assert sorted(v["link"] for v in pull) == [1, 6]
    assert sorted(v["link"] for v in push) == [2, 5]
    for v in pull:
        assert v["value"] == pytest.approx(CFG.actuator.pull_capacity - f[v["link"] - 1], rel=1e-12)


def test_vertical_link_is_reported_not_raised():
    """Bad pose: P_1 straight above B_1 makes link 1 vertical, its frame (18) undefined; the check
    reports a cond violation on link 1 instead of raising for the whole trajectory."""
    x, y = GEOM.B[0, :2] - GEOM.P[0, :2]
    traj = Trajectory("vertical", [0.0, 1.0, 2.0], [[0, 0, 90, 0, 0, 0], [x, y, 90, 0, 0, 0], [0, 0, 90, 0, 0, 0]])
    report = check_trajectory(CFG, GEOM, traj, Payload(), dt=0.5)
    entries = [v for v in report.violations if v["link"] == 1 and v["kind"] == "cond"]
    assert len(entries) == 1 and entries[0]["t"] == 1.0
    json.dumps(report.to_dict(), allow_nan=False)


# ---- the report's shape -----------------------------------------------------------------------

def test_report_dict_has_the_api_shape():
    """docs/API.md safety report: ok, cond_halt, cond_max, t_cond_max, samples {t, cond, lengths[6],
    forces[6]}, violations {t, kind, link 1-6 or null, value, limit}; valid strict JSON."""
    traj = ramp([(0, 0, 0, 100, 0, 0, 0), (3, 0, 0, 130, 0, 0, 0)])
    d = json.loads(json.dumps(check_trajectory(CFG, GEOM, traj, UNBALANCED).to_dict(), allow_nan=False))
    assert d["ok"] is False and isinstance(d["cond_halt"], float)
    assert isinstance(d["cond_max"], float) and 0 <= d["t_cond_max"] <= 3
    assert len(d["samples"]) == 301
    for s in d["samples"]:
        assert set(s) == {"t", "cond", "lengths", "forces", "margins", "speeds", "speed_limits"}
        assert all(len(s[k]) == 6 for k in ("lengths", "forces", "margins", "speeds", "speed_limits"))
    for v in d["violations"]:
        assert {"t", "kind", "link", "value", "limit"} <= set(v)
        assert v["kind"] in {"cond", "length", "load_margin", "speed"}
        assert v["link"] is None or 1 <= v["link"] <= 6


def test_samples_are_decimated_and_keep_cond_max():
    """Documented limit: beyond MAX_REPORT_SAMPLES periods the samples are evenly decimated, always
    with the first, the last and the period of cond_max (here a short yaw bump at t = 33.37 s)."""
    traj = ramp([(0, 0, 0, 80, 0, 0, 0), (33.36, 0, 0, 80, 0, 0, 0), (33.37, 0, 0, 80, 20, 0, 0),
                 (33.38, 0, 0, 80, 0, 0, 0), (100, 0, 0, 80, 0, 0, 0)])
    report = check_trajectory(config_from_dict({"safety": {"speed_margin": 1.0}}), GEOM, traj, Payload())
    assert report.checked_periods == 10001
    ts = [s["t"] for s in report.samples]
    assert len(ts) <= MAX_REPORT_SAMPLES and len(ts) >= MAX_REPORT_SAMPLES - 1
    assert ts == sorted(ts) and ts[0] == 0.0 and ts[-1] == 100.0
    assert report.t_cond_max == pytest.approx(33.37) and report.t_cond_max in ts
    gaps = np.diff(ts)
    assert gaps.max() <= 100 / (MAX_REPORT_SAMPLES - 2) + 0.011


@pytest.mark.parametrize("dt", [0.0, -1.0, math.nan, math.inf])
def test_bad_dt_is_refused(dt):
    """Bad input: dt must be a finite period > 0 s."""
    with pytest.raises(SafetyCheckError, match="dt"):
        check_trajectory(CFG, GEOM, preset("experiment1"), UNBALANCED, dt=dt)


@pytest.mark.parametrize("halt", [1.0, 0.5, -3.0, math.nan, math.inf])
def test_bad_cond_halt_is_refused(halt):
    """Bad input: cond_halt must be finite and > 1 (cond(D) >= 1 for every matrix)."""
    with pytest.raises(SafetyCheckError, match="cond_halt"):
        check_trajectory(CFG, GEOM, preset("experiment1"), UNBALANCED, cond_halt=halt)


def test_dt_is_the_control_period_checked():
    """Property: dt = 0.05 s checks 121 periods of the 6 s Experiment 1; no payload means bare platform."""
    report = check_trajectory(CFG, GEOM, preset("experiment1"), None, dt=0.05)
    assert report.checked_periods == 121 and report.dt == 0.05 and report.payload_kgf == 0.0 and report.ok


def test_speed_limit_is_the_smaller_capacity_of_the_period():
    """Property (43)/(44): the deliverable speed of a control period is the smaller of its two ends'
    (the load changes along it); a sideways move shifts load between links, so capacities fall
    along some periods."""
    cfg = config_from_dict({"safety": {"speed_margin": 0.1}})
    traj = ramp([(0, -15, 0, 80, 0, 0, 0), (1, 15, 0, 80, 0, 0, 0), (2, -15, 0, 80, 0, 0, 0)])
    report = check_trajectory(cfg, GEOM, traj, UNBALANCED, dt=0.02)
    model = StaticsModel.build(CFG, GEOM, UNBALANCED)
    speed = kinds(report, "speed")
    assert speed
    for v in speed:
        i = v["link"] - 1
        t0, t1 = v["t"], min(v["t"] + 0.02, 2.0)
        l0, l1 = (inverse_kinematics(GEOM, traj.pose_at(t))[i] for t in (t0, t1))
        direction = 0 if l1 >= l0 else 1
        caps = [max_link_speeds(static_forces(model, traj.pose_at(t)).f_p, CFG.actuator)[direction][i]
                for t in (t0, t1)]
        assert v["limit"] == pytest.approx(0.1 * min(caps), rel=1e-9)
        assert v["value"] == pytest.approx(abs(l1 - l0) / (t1 - t0), rel=1e-9)


def fast_start():
    """Held for 0.1 s, a fast move to 0.5 s (link speeds past the valves' there, the fastest link
    not the one short of speed), then a slow drift to 5 s."""
    return ramp([(0, 0, 0, 92.65, 0, 0, 0), (0.1, 0, 0, 92.65, 0, 0, 0), (0.5, 11, -7, 101, 13, -6, 3),
                 (4.8, 5, -3, 95, 7, -5, 2), (5.0, 5, -3, 95, 7, -5, 2)])


def test_the_speed_peak_is_the_real_one_with_its_link_time_and_values():
    """The summary's speed row (the closest approach) is the period of the largest speed asked /
    speed available: inside a speed violation, on its link, with the speed asked and available at
    that same period (not the fastest link's peak elsewhere)."""
    r = check_trajectory(CFG, GEOM, fast_start(), UNBALANCED).to_dict()
    s = r["summary"]
    speed = [v for v in r["violations"] if v["kind"] == "speed"]
    assert speed and all(0.1 - 1e-9 <= v["t_start"] and v["t_end"] <= 0.5 + 1e-9 for v in speed)
    assert s["speed_use_max"] > 1
    assert any(v["link"] == s["speed_use_max_link"] and v["t_start"] - 1e-9 <= s["speed_use_max_t"] <= v["t_end"]
               for v in speed)
    assert s["speed_use_max_cm_s"] / s["speed_use_max_limit_cm_s"] == pytest.approx(s["speed_use_max"])
    assert s["speed_max_link"] not in {v["link"] for v in speed}   # the fastest link is not the one short of speed
    # the samples carry the same figures: the chart's peak is the table's
    k = min(range(len(r["samples"])), key=lambda j: abs(r["samples"][j]["t"] - s["speed_use_max_t"]))
    sample = r["samples"][k]
    i = s["speed_use_max_link"] - 1
    assert sample["speeds"][i] / sample["speed_limits"][i] == pytest.approx(s["speed_use_max"])


def test_no_speed_available_is_the_worst_use_not_a_missing_row():
    """Where a link has no load margin left, the valve delivers no speed: any speed asked there is
    the worst use (infinite: null in JSON), and the row still names its link and time."""
    heavy = Payload.from_document({"masses": [{"weight_kgf": 600, "position_cm": [40, 0, 0]}]})
    r = check_trajectory(CFG, GEOM, fast_start(), heavy).to_dict()
    s = r["summary"]
    assert any(v["kind"] == "load_margin" for v in r["violations"])
    assert s["speed_use_max"] is None and s["speed_use_max_link"] in range(1, 7)
    assert s["speed_use_max_limit_cm_s"] == 0.0 and s["speed_use_max_cm_s"] > 0


def test_the_headline_names_what_failed_first():
    """Violations are listed by their start, the headline names the first: speed at 0.1 s, not the
    cond(D) peak that comes later."""
    r = check_trajectory(CFG, GEOM, fast_start(), UNBALANCED, cond_halt=250.0).to_dict()
    kinds = [v["kind"] for v in r["violations"]]
    assert "cond" in kinds and kinds[0] == "speed"
    starts = [v["t_start"] for v in r["violations"]]
    assert starts == sorted(starts)
    first = r["violations"][0]
    assert r["headline"].startswith(f"FAIL — first at t = {first['t_start']:.2f} s: link {first['link']} speed ")
    assert "cond(D)" not in r["headline"].split(";")[0]
    assert f"{r['violation_count']} violations" in r["headline"]


def test_ties_in_time_go_to_the_most_severe():
    """Violations starting at the same period (every link too fast from t = 1 s): the one furthest
    past its limit, relative to the limit, first; the headline names it."""
    r = check_trajectory(CFG, GEOM, ramp([(0, 0, 0, 92.65, 0, 0, 0), (1, 0, 0, 92.65, 0, 0, 0),
                                          (1.3, 0, 0, 110, 0, 0, 0)]), UNBALANCED).to_dict()
    same = [v for v in r["violations"] if v["t_start"] == r["violations"][0]["t_start"]]
    assert len(same) == 6 and {v["kind"] for v in same} == {"speed"}
    excess = [(v["value"] - v["limit"]) / v["limit"] for v in same]
    assert excess == sorted(excess, reverse=True)
    assert f"link {same[0]['link']} speed" in r["headline"]
