"""The loop's calibration in force (command ``set_calibration``): which laws use it, when it may
change, what a run must name, and bad values.

Sources: docs/SPEC.md section 12b ("Where it is in force"); docs/API.md "Calibrations" (the
states in which it changes); the console's rule that a refused command changes nothing.
"""
from __future__ import annotations

import pytest

from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.kinematics import Geometry
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset
from control_core.runtime.commands import check_arguments, command
from control_core.runtime.loop import ControlLoop, RunSpec, StateError, default_tau, default_tau_at
from support.hidden_plant import hidden_model, hidden_values

CFG = load_config(None)
GEOM = Geometry.from_config(CFG)
TRAJ = preset("experiment1")
PAYLOAD = unbalanced_payload(GEOM)


def make_loop() -> ControlLoop:
    driver = SimulatorDriver(CFG, plant="ideal", payload=PAYLOAD, initial_pose=TRAJ.pose_at(0.0))
    loop = ControlLoop(CFG, driver, PAYLOAD)
    loop.step()
    return loop


def test_a_run_uses_the_calibrated_gain_and_tau_and_names_its_calibration():
    loop = make_loop()
    values = hidden_values(CFG, 2)
    loop.set_calibration(values, "cal-2")
    assert loop.calibration_id == "cal-2"
    loop.start_run(RunSpec(run_id="r", trajectory=TRAJ, controller="computed_force", calibration_id="cal-2"))
    want_tau = default_tau(CFG, GEOM, TRAJ, PAYLOAD, hidden_model(CFG, 2))
    assert loop._slot.pending_run.law.tau == pytest.approx(want_tau)
    assert loop._slot.pending_run.law.model.values() == hidden_model(CFG, 2).values()
    assert want_tau != pytest.approx(default_tau(CFG, GEOM, TRAJ, PAYLOAD))


def test_a_run_asked_for_under_another_calibration_is_refused():
    loop = make_loop()
    loop.set_calibration(hidden_values(CFG, 1), "cal-1")
    with pytest.raises(ValueError, match="'cal-0'.*'cal-1' is in force"):
        loop.start_run(RunSpec(run_id="r", trajectory=TRAJ, controller="constant", calibration_id="cal-0"))
    with pytest.raises(ValueError, match="None.*'cal-1'"):
        loop.start_run(RunSpec(run_id="r", trajectory=TRAJ, controller="constant"))
    assert loop.state == "idle" and loop._slot.pending_run is None


def test_the_calibration_does_not_change_during_a_run_and_back_to_nominal_after():
    loop = make_loop()
    loop.start_run(RunSpec(run_id="r", trajectory=TRAJ, controller="constant"))
    with pytest.raises(StateError, match="cannot change the calibration"):
        loop.set_calibration(hidden_values(CFG, 1), "cal-1")
    for _ in range(50):
        loop.step()
    assert loop.state in ("initial_test", "homing", "running")
    with pytest.raises(StateError):
        loop.set_calibration(None, None)
    assert loop.calibration_id is None and loop._ctx.link_model is None
    loop.halt("test")
    loop.step()
    loop.set_calibration(hidden_values(CFG, 1), "cal-1")       # halted: it may change
    loop.set_calibration(None, None)
    assert loop.calibration_id is None and loop._ctx.link_model is None


def test_modes_build_their_laws_with_the_calibration():
    loop = make_loop()
    loop.set_calibration(hidden_values(CFG, 3), "cal-3")
    loop.engage()
    for _ in range(3):
        loop.step()
    assert loop.state == "moving"
    law = loop._slot.active.law
    assert law.model is loop._ctx.link_model
    z = 0.5 * (float(TRAJ.pose_at(0.0)[2]) + 92.65)      # the move's middle height (engage: the neutral pose)
    calibrated = default_tau_at(CFG, GEOM, z, PAYLOAD, hidden_model(CFG, 3))
    assert law.tau == pytest.approx(calibrated, rel=1e-3)
    assert abs(calibrated / default_tau_at(CFG, GEOM, z, PAYLOAD) - 1) > 0.05


@pytest.mark.parametrize("values,cal_id,needle", [
    ({"c_w_pull": [25, 25, 25, -1, 25, 25]}, "x", "c_w_pull: link 4 is -1"),
    ({"deadband_v": 12.0}, "x", "deadband_v"),
    ({"stiction": 1.0}, "x", "unknown link model parameter"),
    ({"p_s_kgf_cm2": "high"}, "x", "p_s_kgf_cm2 must be one number"),
    (None, "x", "both"),
    ({}, None, "both"),
])
def test_bad_values_are_refused_and_change_nothing(values, cal_id, needle):
    loop = make_loop()
    loop.set_calibration(hidden_values(CFG, 1), "cal-1")
    with pytest.raises(ValueError, match=needle):
        loop.set_calibration(values, cal_id)
    assert loop.calibration_id == "cal-1"
    assert loop._ctx.link_model.values() == hidden_model(CFG, 1).values()


def test_the_command_is_declared_with_its_argument_types():
    cmd = command("set_calibration")
    assert check_arguments(cmd, {}) == {"values": None, "calibration_id": None}
    with pytest.raises(ValueError, match="'values' must be dict"):
        check_arguments(cmd, {"values": [1, 2]})
    with pytest.raises(ValueError, match="'calibration_id' must be str"):
        check_arguments(cmd, {"values": {}, "calibration_id": 7})
