"""The controller limits inside the loop (control_core/runtime/loop.py, control_core/control/laws.py): every
controller the loop builds — a run's, a stream's, a mode's own — is checked by the one definition
of ``[limits.controller]``, and a mode change resets the controller to its own parameters.

Sources: ``[limits.controller]`` and ``[motion]`` of config/platform.toml; τ of eq. (49)
(docs/SPEC.md) at the pose held."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.config import load_config
from control_core.control.laws import ParameterLimitError, build_controller, parameter_violations
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.geometry import Geometry
from control_core.runtime.loop import ControlLoop, RunSpec, default_tau_at
from control_core.model.statics import Payload
from control_core.planning.trajectory import preset

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
D2R = math.pi / 180
NEUTRAL = np.array(CFG.motion.neutral_pose, float) * np.array([1, 1, 1, D2R, D2R, D2R])
PARK = np.array(CFG.motion.park_pose, float) * np.array([1, 1, 1, D2R, D2R, D2R])


def with_controller_limits(**update):
    lim = CFG.limits
    return CFG.model_copy(update={"limits": lim.model_copy(update={"controller": lim.controller.model_copy(
        update=update)})})


def holding_loop(cfg=CFG):
    driver = SimulatorDriver(cfg, plant="ideal", payload=Payload(), initial_pose=NEUTRAL, seed=3)
    loop = ControlLoop(cfg, driver, Payload())
    loop.step()
    loop.engage()
    for _ in range(int(20 / DT)):
        loop.step()
        if loop.state == "holding":
            return loop
    pytest.fail(f"not holding: {loop.state} ({loop.halt_reason})")


@pytest.mark.parametrize("gain,tau,field,limit", [
    (50.0, None, "gain", CFG.gain_range[1]), (1e-6, None, "gain", CFG.gain_range[0]),
    (None, 50.0, "tau", CFG.limits.controller.tau_max_s), (None, 0.02, "tau", CFG.limits.controller.tau_min_s),
    (math.inf, None, "gain", CFG.gain_range[0]), (math.nan, None, "gain", CFG.gain_range[0]),
    (-1.0, None, "gain", CFG.gain_range[0]), (None, True, "tau", CFG.limits.controller.tau_min_s)])
def test_one_definition_names_field_value_limit_unit(gain, tau, field, limit):
    items = parameter_violations(CFG, gain, tau)
    assert len(items) == 1 and items[0]["field"] == field
    assert items[0]["limit"] == pytest.approx(limit)
    assert items[0]["unit"] == ("V/cm" if field == "gain" else "s")
    with pytest.raises(ParameterLimitError) as exc:
        build_controller("constant" if field == "gain" else "computed_force", CFG, DT, gain=gain, tau=tau,
                         default_tau=lambda: 0.16)
    assert exc.value.items == items


def test_the_loop_refuses_a_stream_outside_the_limits_and_changes_nothing():
    loop = holding_loop()
    before = loop.motion_status()
    for kwargs in ({"controller": "constant", "gain": 50.0}, {"tau": 50.0}, {"tau": 0.02},
                   {"controller": "computed_force", "gain": 50.0}):
        with pytest.raises(ParameterLimitError):
            loop.stream_start(**kwargs)
        assert loop.state == "holding" and loop.motion_status()["tau"] == before["tau"]
    with pytest.raises(ParameterLimitError):
        loop.start_run(RunSpec("r", preset("experiment1"), "constant", gain=50.0))
    # No target for 2 s after the refusals: nothing moves.
    u = []
    for _ in range(int(2 / DT)):
        u.append(np.abs(loop.step().u).max())
    assert max(u) < 0.5 and loop.state == "holding"


def test_a_mode_whose_own_controller_is_outside_the_limits_is_refused():
    """A configuration whose τ range excludes (49)'s value at the neutral pose: engage and park
    are refused naming τ, and nothing moves."""
    tau = default_tau_at(CFG, GEOM, float(NEUTRAL[2]), Payload())
    cfg = with_controller_limits(tau_min_s=round(tau * 2, 3))
    driver = SimulatorDriver(cfg, plant="ideal", payload=Payload(), initial_pose=PARK, seed=3)
    loop = ControlLoop(cfg, driver, Payload())
    loop.step()
    for command in (loop.engage, loop.park, lambda: loop.move(NEUTRAL)):
        with pytest.raises(ParameterLimitError) as exc:
            command()
        assert exc.value.items[0]["field"] == "tau" and exc.value.items[0]["unit"] == "s"
        assert loop.state == "idle" and loop.motion_status() is None


def test_stream_stop_and_a_lost_stream_reset_the_controller():
    loop = holding_loop()
    tau0 = loop.motion_status()["tau"]
    loop.stream_start("constant", gain=CFG.gain_range[1])
    assert loop.motion_status()["controller"] == "constant"
    loop.stream_stop()
    m = loop.motion_status()
    assert (m["controller"], m["gain"], m["tau"]) == ("computed_force", None, pytest.approx(tau0, rel=1e-3))
    loop.stream_start(tau=1.5)
    loop.stream_stop()
    loop.stream_start()
    assert loop.motion_status()["tau"] == pytest.approx(tau0, rel=1e-3)
    loop.stream_stop()
    # A stream lost until it parks: the park's own τ, not the stream's.
    loop.stream_start(tau=1.5)
    for _ in range(int((CFG.motion.stream_park_s + 0.5) / DT)):
        loop.step()
        if loop.state == "parking":
            break
    assert loop.state == "parking"
    m = loop.motion_status()
    assert m["kind"] == "park" and m["tau"] != pytest.approx(1.5)
    assert CFG.limits.controller.tau_min_s <= m["tau"] <= CFG.limits.controller.tau_max_s


def test_the_envelope_cond_limit_follows_the_halt_threshold():
    loop = holding_loop()
    assert loop.envelope_cond_limit == CFG.envelope_cond_limit() == CFG.motion.stream_cond_limit
    loop.set_thresholds(cond_halt=200.0)
    assert loop.envelope_cond_limit == pytest.approx((1 - CFG.motion.stream_cond_margin) * 200.0)
    loop.set_thresholds(cond_halt=5000.0)
    assert loop.envelope_cond_limit == CFG.motion.stream_cond_limit
    loop.set_thresholds(cond_halt=250.0)
    loop.halt("test")
    loop.step()
    loop.reset()
    loop.set_payload(Payload())   # a new payload keeps the envelope under the threshold in force
    assert loop.envelope_cond_limit == pytest.approx((1 - CFG.motion.stream_cond_margin) * 250.0)
