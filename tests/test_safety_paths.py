"""The control core's checks the server calls (control_core.safety.offline): the reachability of a
trajectory and of a motion target, the generator's path to a target, cond(D) along a trajectory;
and the one definition of the link-length range (kinematics.length_range, safety.length_range)."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.model import kinematics
from control_core.safety import offline as safety
from control_core.config import load_config
from control_core.model.kinematics import Geometry, inverse_kinematics
from control_core.planning.generator import MotionError, MotionLimits, generated_path
from control_core.model.pose import pose_from_api
from control_core.model.statics import Payload
from control_core.planning.trajectory import parse_document, preset

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
LINKS = CFG.links


def mid_z() -> float:
    """A z (cm) at which every link is near mid-stroke, found by bisection on link 1's length."""
    lo, hi = 40.0, 140.0
    target = 0.5 * (LINKS.min_length_cm + LINKS.max_length_cm)
    for _ in range(60):
        z = 0.5 * (lo + hi)
        if inverse_kinematics(GEOM, np.array([0, 0, z, 0, 0, 0.0]))[0] < target:
            lo = z
        else:
            hi = z
    return 0.5 * (lo + hi)


def test_one_length_range_with_and_without_a_margin():
    lo, hi = safety.length_range(LINKS)
    assert safety.length_range is kinematics.length_range
    assert lo == pytest.approx(LINKS.min_length_cm - LINKS.length_tolerance_cm)
    assert hi == pytest.approx(LINKS.max_length_cm + LINKS.length_tolerance_cm)
    wlo, whi = safety.length_range(LINKS, 0.25)
    assert (wlo, whi) == pytest.approx((lo - 0.25, hi + 0.25))


def test_check_lengths_refuses_just_past_the_range_and_accepts_its_edge():
    lo, hi = safety.length_range(LINKS)
    kinematics.check_lengths(np.array([lo, hi, lo, hi, lo, hi]), LINKS)
    with pytest.raises(ValueError, match=r"link 3 length .* outside"):
        kinematics.check_lengths(np.array([lo, hi, hi + 1e-6, hi, lo, hi]), LINKS)


def test_the_papers_experiment_is_reachable_and_a_high_pose_is_not():
    assert safety.unreachable_sample(CFG, GEOM, preset("experiment1")) is None
    z = mid_z()
    traj = parse_document({"name": "up", "samples": [
        {"t": 0.0, "x": 0, "y": 0, "z": z, "alpha": 0, "beta": 0, "gamma": 0},
        {"t": 1.0, "x": 0, "y": 0, "z": z + 200.0, "alpha": 0, "beta": 0, "gamma": 0}]})
    found = safety.unreachable_sample(CFG, GEOM, traj)
    assert found is not None and found[0] == 1
    assert "outside the workspace" in found[1] and f"{LINKS.max_length_cm}" in found[1]


def test_an_unreachable_target_is_one_length_violation_per_link_without_a_path():
    report = safety.target_length_report(CFG, GEOM, np.array([0, 0, mid_z() + 200.0, 0, 0, 0]))
    assert report is not None and report["ok"] is False
    assert report["violation_count"] == len(report["violations"]) == 6
    assert all(v["kind"] == "length" and v["t"] is None and v["unit"] == "cm"
               and v["limit"] == LINKS.max_length_cm and v["value"] > LINKS.max_length_cm
               for v in report["violations"])
    assert report["message"].startswith("target outside the workspace: link 1")
    assert safety.target_length_report(CFG, GEOM, np.array([0, 0, mid_z(), 0, 0, 0])) is None


def test_the_generated_path_ends_at_the_target_at_rest_and_slower_is_longer():
    z = mid_z()
    start, target = np.array([0, 0, z, 0, 0, 0.0]), pose_from_api([2.0, -1.0, z + 3.0, 0, 0, 5.0])
    full = generated_path(MotionLimits.from_config(CFG), DT, start, target)
    half = generated_path(MotionLimits.from_config(CFG), DT, start, target, speed_scale=0.5)
    assert np.allclose(full[0], start) and np.allclose(full[-1], target, atol=1e-9)
    assert half.shape[0] > full.shape[0] >= 2
    with pytest.raises(MotionError, match="longer than 0.1 s"):
        generated_path(MotionLimits.from_config(CFG), DT, start, target, max_s=0.1)
    with pytest.raises(MotionError, match="speed_scale"):
        generated_path(MotionLimits.from_config(CFG), DT, start, target, speed_scale=1.5)


def test_check_motion_reports_the_path_and_the_unreachable_target():
    z = mid_z()
    start = np.array([0, 0, z, 0, 0, 0.0])
    ok = safety.check_motion(CFG, GEOM, start, pose_from_api([0, 0, z + 2.0, 0, 0, 3.0]), 1.0, Payload(), DT)
    assert ok["ok"] is True and ok["trajectory"] == "move" and ok["checked_periods"] >= 2
    far = safety.check_motion(CFG, GEOM, start, np.array([0, 0, z + 200.0, 0, 0, 0]), 1.0, Payload(), DT)
    assert far["ok"] is False and far["message"].startswith("target outside the workspace")


def test_check_motion_allows_a_start_within_the_sensor_margin_past_the_range():
    # A measured start pose whose lengths read past the range by less than the sensor margin.
    lo, _ = safety.length_range(LINKS)
    margin = CFG.safety.sensor_range_margin_cm
    z_lo, z_hi = 20.0, mid_z()
    for _ in range(60):
        z = 0.5 * (z_lo + z_hi)
        if inverse_kinematics(GEOM, np.array([0, 0, z, 0, 0, 0.0]))[0] < lo - 0.5 * margin:
            z_lo = z
        else:
            z_hi = z
    start = np.array([0, 0, z_hi, 0, 0, 0.0])
    assert inverse_kinematics(GEOM, start).min() < lo
    report = safety.check_motion(CFG, GEOM, start, np.array([0, 0, mid_z(), 0, 0, 0.0]), 1.0, Payload(), DT)
    assert not [v for v in report["violations"] if v["kind"] == "length"]


def test_cond_along_equals_the_off_line_check():
    traj = preset("experiment1")
    times, cond = safety.cond_along(CFG, GEOM, traj, Payload(), 0.05)
    report = safety.check_trajectory(CFG, GEOM, traj, Payload(), dt=0.05)
    assert times.shape == cond.shape == (report.checked_periods,)
    assert float(np.max(cond)) == pytest.approx(report.cond_max, rel=1e-9)
    assert times[int(np.argmax(cond))] == pytest.approx(report.t_cond_max)
