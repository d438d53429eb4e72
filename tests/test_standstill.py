"""Motion the console did not command (control_core/safety/rules.py `Standstill`): while it commands
zero valves (idle, the initial test, done, parked, halted) or holds, a link that moves beyond the
noise halts the loop with "platform moving while <state> — external command or valve fault"
within 0.2 s; while already halted the halt reason and the warnings say so. On the simulator with
an external command injected (a foreign master, a valve stuck open), and no false alarm from the
realistic plant's noise at rest.

Sources: the thresholds are ``safety.standstill_*`` of config/platform.toml; the link speeds of
eqs. (43)/(44) (docs/SPEC.md) set how fast an external command moves a link."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.config import config_from_dict, load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.errors import ConfigError
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.model.statics import Payload, unbalanced_payload
from control_core.model.geometry import Geometry
from control_core.planning.trajectory import preset

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
D2R = math.pi / 180
PARK = np.array(CFG.motion.park_pose, float) * np.array([1, 1, 1, D2R, D2R, D2R])
NEUTRAL = np.array(CFG.motion.neutral_pose, float) * np.array([1, 1, 1, D2R, D2R, D2R])
#: A foreign master: about 8 cm/s on every link (+25 cm in 3 s). 0.5 V gives a few cm/s.
FOREIGN_U = np.full(6, 0.5)
WITHIN_CYCLES = int(round(0.2 / DT))


def make(plant="realistic", start=PARK, payload=None, cfg=CFG):
    payload = payload if payload is not None else Payload()
    driver = SimulatorDriver(cfg, plant=plant, payload=payload, initial_pose=start, seed=4)
    loop = ControlLoop(cfg, driver, payload)
    return loop, driver


def steps(loop, seconds: float, until=None):
    for _ in range(int(round(seconds / DT))):
        rec = loop.step()
        if until is not None and until(rec):
            return rec
    return None


def to_state(loop, state: str, max_s: float = 30.0) -> None:
    rec = steps(loop, max_s, lambda r: r.state == state)
    assert rec is not None, f"still {loop.state} ({loop.halt_reason})"


def cycles_to_halt(loop, driver, u=FOREIGN_U, max_cycles=100) -> int:
    driver.external_command(u)
    for n in range(1, max_cycles + 1):
        loop.step()
        if loop.state == "halted":
            return n
    pytest.fail(f"no halt within {max_cycles} cycles: {loop.state}")


def settle(loop) -> None:
    steps(loop, CFG.safety.standstill_settle_s + 0.2)


def test_idle_at_park_then_a_foreign_command_halts_within_0_2_s():
    loop, driver = make()
    steps(loop, 2.0)
    assert loop.state == "idle", loop.halt_reason
    n = cycles_to_halt(loop, driver)
    assert n <= WITHIN_CYCLES, n
    assert loop.halt_reason.startswith("platform moving while idle — external command or valve fault: link ")
    assert "the console commands zero" in loop.halt_reason


def test_parked_holding_and_done_each_halt_on_a_foreign_command():
    loop, driver = make()
    steps(loop, 0.5)
    loop.engage()
    to_state(loop, "holding")
    settle(loop)
    n = cycles_to_halt(loop, driver, u=np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    assert n <= WITHIN_CYCLES and "while holding" in loop.halt_reason and "link 3" in loop.halt_reason, \
        loop.halt_reason
    driver.external_command(None)
    steps(loop, 0.3)
    loop.reset()
    loop.park()
    to_state(loop, "parked")
    settle(loop)
    n = cycles_to_halt(loop, driver)
    assert n <= WITHIN_CYCLES and "while parked" in loop.halt_reason, loop.halt_reason
    driver.external_command(None)
    steps(loop, 0.3)
    loop.reset()
    loop.start_run(RunSpec("r", preset("experiment1"), "computed_force"))
    to_state(loop, "done", 60)
    settle(loop)
    n = cycles_to_halt(loop, driver, u=-FOREIGN_U)
    assert n <= WITHIN_CYCLES and "while done" in loop.halt_reason, loop.halt_reason


def test_motion_while_halted_is_in_the_halt_reason_and_the_warnings():
    loop, driver = make()
    steps(loop, 0.5)
    loop.halt("operator halt")
    steps(loop, 1.0)
    driver.external_command(FOREIGN_U)
    seen = None
    for n in range(1, 60):
        rec = loop.step()
        if "platform moving while halted" in (loop.halt_reason or ""):
            seen = n
            break
    assert seen is not None and seen <= WITHIN_CYCLES, loop.halt_reason
    assert loop.halt_reason.startswith("operator halt; then platform moving while halted — external command")
    assert any("platform moving while halted" in w for w in rec.warnings)
    assert loop.state == "halted"
    # It keeps moving: warned again each time it moves on by the tolerance; the reason once.
    warned = sum(any("platform moving while halted" in w for w in loop.step().warnings) for _ in range(100))
    assert warned >= 2 and loop.halt_reason.count("platform moving") == 1
    # Stopped, reset: a new reference where it now stands, no halt for where it went.
    driver.external_command(None)
    steps(loop, 0.3)
    loop.reset()
    steps(loop, 3.0)
    assert loop.state == "idle", loop.halt_reason


@pytest.mark.parametrize("plant", ["realistic", "ideal"])
def test_no_false_alarm_at_rest_holding_parked_and_after_a_run(plant):
    payload = unbalanced_payload(GEOM)
    loop, driver = make(plant, payload=payload)
    steps(loop, 5.0)
    assert loop.state == "idle", loop.halt_reason
    loop.engage()
    to_state(loop, "holding")
    steps(loop, 5.0)
    assert loop.state == "holding", loop.halt_reason
    loop.start_run(RunSpec("r", preset("experiment1"), "constant", gain=CFG.gain_range[1]))
    to_state(loop, "done", 60)
    steps(loop, 3.0)
    assert loop.state == "done", loop.halt_reason
    loop.park()
    to_state(loop, "parked")
    steps(loop, 5.0)
    assert loop.state == "parked", loop.halt_reason


def test_a_slow_creep_halts_at_the_drift_limit():
    """A creep slower than tolerance / window (a leak, an amplifier offset) halts once the link
    is standstill_drift_cm from where it stood."""
    loop, driver = make("ideal", start=NEUTRAL)
    steps(loop, 1.0)
    s = CFG.safety
    speed = 0.5 * s.standstill_tolerance_cm / s.standstill_window_s   # cm/s, under the window's rule
    # The ideal plant's link speed per volt at this load: measured, then the voltage for `speed`.
    driver.external_command(np.array([0.01, 0, 0, 0, 0, 0]))
    x0 = driver.truth()["xi"][0]
    steps(loop, 0.5)
    per_volt = (driver.truth()["xi"][0] - x0) / 0.5 / 0.01
    driver.external_command(np.array([speed / per_volt, 0, 0, 0, 0, 0]))
    rec = steps(loop, 2 * s.standstill_drift_cm / speed, lambda r: r.state == "halted")
    assert rec is not None, "the creep was never noticed"
    assert "link 1 is" in loop.halt_reason and "from where it stood still" in loop.halt_reason, loop.halt_reason


@pytest.mark.parametrize("change,named", [
    ({"standstill_tolerance_cm": 0.05}, "standstill_tolerance_cm"),
    ({"standstill_tolerance_cm": 0.0}, "standstill_tolerance_cm"),
    ({"standstill_tolerance_cm": math.nan}, "standstill_tolerance_cm"),
    ({"standstill_drift_cm": 0.3}, "standstill_drift_cm"),
    ({"standstill_window_s": 0.001}, "standstill_window_s"),
    ({"standstill_settle_s": -1.0}, "standstill_settle_s"),
])
def test_thresholds_are_validated_with_their_units(change, named):
    data = CFG.model_dump()
    data["safety"].update(change)
    with pytest.raises((ConfigError, ValueError), match=named):
        config_from_dict(data)


def test_the_external_command_is_checked():
    _, driver = make("ideal")
    for bad in (np.full(6, 11.0), np.full(5, 0.1), [math.nan] * 6):
        with pytest.raises(ValueError, match="6 finite voltages"):
            driver.external_command(bad)
