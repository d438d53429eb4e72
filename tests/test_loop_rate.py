"""Rules set in seconds keep their meaning at another control rate: at 1000 Hz a stuck LVDT halts
after safety.stuck_sensor_s (250 cycles), not after the 25 cycles it takes at 100 Hz."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.config import config_from_dict, load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset

BASE = load_config()


def loop_at(rate_hz: float):
    doc = BASE.model_dump()
    doc["control"]["rate_hz"] = rate_hz
    cfg = config_from_dict(doc)
    payload = unbalanced_payload(Geometry.from_config(cfg))
    drv = SimulatorDriver(cfg, plant="realistic", payload=payload,
                          initial_pose=np.array([0.0, 0.0, 65.0, 0.0, 0.0, 0.0]), seed=5)
    return ControlLoop(cfg, drv, payload), drv, cfg


def cycles_to_stuck_halt(rate_hz: float) -> tuple[int, float]:
    loop, drv, cfg = loop_at(rate_hz)
    loop.step()
    loop.start_run(RunSpec("r", preset("experiment1"), "computed_force"))
    while True:
        rec = loop.step()
        assert rec.state in ("initial_test", "homing", "running"), loop.halt_reason
        if rec.state == "running" and rec.t >= 1.5:
            break
    drv.inject("lvdt_stuck", 5)
    for n in range(1, int(2.0 * rate_hz)):
        if loop.step().state == "halted":
            assert "LVDT 5 stuck" in loop.halt_reason, loop.halt_reason
            return n, n / rate_hz
    raise AssertionError(f"not halted within 2 s at {rate_hz} Hz")


@pytest.mark.slow
def test_a_stuck_lvdt_halts_after_the_same_time_at_100_and_1000_hz():
    n100, s100 = cycles_to_stuck_halt(100.0)
    n1000, s1000 = cycles_to_stuck_halt(1000.0)
    stuck_s = BASE.safety.stuck_sensor_s
    assert n100 == round(stuck_s * 100) + 1
    assert n1000 >= round(stuck_s * 1000) + 1          # counted in seconds, not in cycles
    assert stuck_s <= s1000 <= stuck_s + 0.1 and abs(s1000 - s100) <= 0.1
