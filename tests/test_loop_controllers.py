"""Controllers as objects: each validates its parameter and computes its gains through
control_core.control.gains; a new controller is one class and one registry entry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.control import laws as controllers
from control_core.config import load_config
from control_core.control.gains import computed_force_gain, constant_gain
from control_core.control.laws import (CONTROLLERS, REGISTRY, ComputedForceGain, ConstantGain, Controller,
                                      build_controller)
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.errors import LoadMarginFault
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset

CFG = load_config()
DT = 1.0 / CFG.control.rate_hz
F = np.array([-60.0, -55.0, -50.0, -58.0, -52.0, -57.0])
E = np.array([0.1, -0.2, 0.0, 0.3, -0.05, 0.02])


def test_the_registry_is_the_api_list():
    assert CONTROLLERS == ("constant", "computed_force") == tuple(REGISTRY)


def test_the_gains_are_those_of_the_tested_functions():
    np.testing.assert_array_equal(ConstantGain(2.5).gains(F, E), constant_gain(2.5, E))
    np.testing.assert_array_equal(ComputedForceGain(0.16, CFG.actuator, DT).gains(F, E),
                                  computed_force_gain(0.16, F, E, CFG.actuator))


@pytest.mark.parametrize("gain", [0, -1.0, math.nan, math.inf, True, "1.8", None])
def test_a_bad_constant_gain_is_refused_naming_it(gain):
    with pytest.raises(ValueError, match="gain must be a finite number > 0 V/cm"):
        ConstantGain(gain)


@pytest.mark.parametrize("tau,match", [(0.0, "tau must be a finite number > 0 s"), (math.nan, "> 0 s"),
                                       (-0.1, "> 0 s"), (0.015, "below two control periods")])
def test_a_bad_tau_is_refused_naming_it(tau, match):
    with pytest.raises(ValueError, match=match):
        ComputedForceGain(tau, CFG.actuator, DT)


def test_build_controller_defaults_and_unknown_names():
    assert build_controller("constant", CFG, DT).gain == CFG.control.k_star
    assert build_controller("computed_force", CFG, DT, default_tau=lambda: 0.2).tau == 0.2
    with pytest.raises(ValueError, match="controller must be one of"):
        build_controller("pid", CFG, DT)
    with pytest.raises(ValueError, match="tau must be given"):
        build_controller("computed_force", CFG, DT)


def test_a_load_margin_fault_propagates():
    with pytest.raises(LoadMarginFault, match="link 2"):
        ComputedForceGain(0.16, CFG.actuator, DT).gains(np.array([0.0, -1e9, 0, 0, 0, 0]), np.ones(6))


class HalfGain(Controller):
    """Half the constant gain k*: a controller added by one class and one registry entry."""

    name = "half"

    def __init__(self, gain: float):
        self.gain = gain

    @classmethod
    def create(cls, cfg, dt, gain=None, tau=None, default_tau=None):
        return cls(0.5 * cfg.control.k_star)

    def gains(self, f, e):
        return constant_gain(self.gain, e)


def test_a_new_controller_is_one_class_and_one_registration(monkeypatch):
    monkeypatch.setitem(controllers.REGISTRY, "half", HalfGain)
    geom = Geometry.from_config(CFG)
    payload = unbalanced_payload(geom)
    traj = preset("experiment1")
    loop = ControlLoop(CFG, SimulatorDriver(CFG, plant="ideal", payload=payload, initial_pose=traj.pose_at(0.0)),
                       payload)
    loop.step()
    loop.start_run(RunSpec("h", traj, "half"))
    for _ in range(2000):
        rec = loop.step()
        if rec.state == "running":
            np.testing.assert_allclose(rec.k, 0.5 * CFG.control.k_star)
        if loop.state in ("done", "halted"):
            break
    assert loop.state == "done", loop.halt_reason
    metrics = loop.run_metrics("h")
    assert metrics["controller"] == "half" and metrics["gain"] == 0.5 * CFG.control.k_star


def test_the_controller_limits_are_one_set_of_ranges_behind_the_check_and_the_schema():
    from server.operation.limits import apply_limits

    ranges = controllers.parameter_ranges(CFG)
    lim = CFG.limits.controller
    assert (ranges["gain"].lo, ranges["gain"].hi) == pytest.approx(
        (lim.gain_min_k_star * CFG.control.k_star, lim.gain_max_k_star * CFG.control.k_star))
    assert (ranges["tau"].lo, ranges["tau"].hi, ranges["tau"].unit) == (lim.tau_min_s, lim.tau_max_s, "s")
    for r in ranges.values():
        at_edges = {"gain": None, "tau": None}
        for edge in (r.lo, r.hi):
            assert controllers.parameter_violations(CFG, **{**at_edges, r.field: edge}) == []
        for outside, bound in ((r.lo * 0.999, r.lo), (r.hi * 1.001, r.hi)):
            (bad,) = controllers.parameter_violations(CFG, **{**at_edges, r.field: outside})
            assert (bad["field"], bad["unit"]) == (r.field, r.unit)
            assert bad["limit"] == pytest.approx(bound)
    schema = {"components": {"schemas": {m: {"properties": {"gain": {"type": "number"}, "tau": {"type": "number"}}}
                                         for m in ("RunRequest", "StreamStartRequest")}}}
    props = apply_limits(schema, CFG)["components"]["schemas"]
    for model in ("RunRequest", "StreamStartRequest"):
        for r in ranges.values():
            prop = props[model]["properties"][r.field]
            assert (prop["minimum"], prop["maximum"]) == pytest.approx((r.lo, r.hi))
