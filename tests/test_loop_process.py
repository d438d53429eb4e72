"""The loop in its own process (server/loop_process.py) behind ControlLoop's interface."""
from __future__ import annotations

import time

import pytest

from control_core.config import load_config
from control_core.kinematics import Geometry
from control_core.loop import RunSpec, StateError
from control_core.statics import unbalanced_payload
from control_core.trajectory import preset
from server.loop_process import LoopProcess

BASE = load_config()
CFG = BASE.model_copy(update={"control": BASE.control.model_copy(update={"initial_test_s": 0.2, "homing_min_s": 0.2})})


def wait_for(pred, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.01)


@pytest.mark.slow
def test_run_halt_reset_and_errors_cross_the_process_boundary():
    """Same behaviour as the in-thread loop: records reach the sink, errors keep their type
    (StateError → 409, ValueError → 422 at the edge), the halt latches with zero valves, and a
    dead process reads as halted."""
    records = []
    lp = LoopProcess(CFG, {"kind": "simulator", "plant": "ideal", "seed": 1}, record_sink=records.append, speed=10)
    try:
        wait_for(lambda: lp.snapshot().get("cycle", 0) > 2)
        lp.set_payload(unbalanced_payload(Geometry.from_config(CFG)))
        with pytest.raises(ValueError):
            lp.start_run(RunSpec("bad", preset("experiment1"), "constant", gain=-1.0))
        lp.start_run(RunSpec("a", preset("experiment1"), "computed_force"))
        with pytest.raises(StateError):
            lp.start_run(RunSpec("b", preset("experiment1"), "constant"))
        wait_for(lambda: lp.state == "done")
        m = lp.run_metrics("a")
        assert m["status"] == "done" and m["spread_max_cm"] < 0.01  # ideal plant, issue 3
        # Records arrive in batches, one period behind the state.
        wait_for(lambda: records and records[-1].state == "done", timeout=2)
        assert [r for r in records if r.state == "running"]

        lp.start_run(RunSpec("c", preset("experiment1"), "constant"))
        wait_for(lambda: lp.state == "running")
        lp.halt("operator halt (test)")
        assert lp.state == "halted" and lp.halt_reason == "operator halt (test)"
        wait_for(lambda: records[-1].run_id == "c" and records[-1].state == "halted")
        assert all(u == 0.0 for u in records[-1].u)
        with pytest.raises(StateError):
            lp.start_run(RunSpec("d", preset("experiment1"), "constant"))
        lp.reset()
        assert lp.state == "idle"
        assert lp.run_id == "c"  # the last run
        assert lp.thresholds()["cond_halt"] == CFG.safety.cond_halt
    finally:
        lp.close()
    assert lp.state == "halted"
    lp.halt("after close")  # never raises
