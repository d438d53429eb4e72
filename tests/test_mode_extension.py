"""A new operating mode in one file (tests/support/nod.py: its controller, its loop method and
one command declaration; docs/ARCHITECTURE.md, "A new operating mode"), run end to end: in the
loop on the simulator, and through the real loop process, whose proxy and dispatch come from the
declaration alone. Sources: docs/ARCHITECTURE.md; docs/SPEC.md section 17 (the motion limits)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.runtime.states import StateError
from server.loop_host.process import LoopProcess
from support.nod import NOD, NodLoop
from support.wait import wait_until

CFG = load_config()


def step_until(loop, predicate, limit_s: float, seen=None):
    for _ in range(int(limit_s * CFG.control.rate_hz)):
        rec = loop.step()
        if seen is not None:
            seen.append(rec)
        if predicate(rec):
            return rec
    raise AssertionError(f"not reached in {limit_s} s of cycles; the loop is {loop.state}")


def engaged_loop():
    loop = NodLoop(CFG, SimulatorDriver(CFG, plant="ideal"))
    loop.engage()
    rec = step_until(loop, lambda r: loop.state == "holding", 30.0)
    return loop, rec.pose_cmd.copy()


def test_the_nod_mode_tilts_both_ways_and_holds_where_it_started():
    loop, start = engaged_loop()   # the pose held: where the nod starts and ends
    records = []
    loop.nod(degrees=3.0, times=2)
    assert loop.state == "moving" and loop.motion_status()["kind"] == "nod"
    session = loop.motion_status()["session"]
    assert session.startswith("nod-")
    step_until(loop, lambda r: loop.state == "holding", 30.0, records)
    beta = np.degrees([r.pose_cmd[4] for r in records if r.pose_cmd is not None])
    assert beta.max() == pytest.approx(math.degrees(start[4]) + 3.0, abs=0.05)
    assert beta.min() == pytest.approx(math.degrees(start[4]) - 3.0, abs=0.05)
    # Two nods: the commanded pitch crosses the start pitch going down at least twice (up, down, up, down, back).
    signs = np.sign(beta - math.degrees(start[4]))
    assert np.count_nonzero(np.diff(signs[signs != 0]) < 0) >= 2
    np.testing.assert_allclose(records[-1].pose_cmd, start, atol=1e-6)
    assert all(r.session == session for r in records)
    assert np.all(np.abs(np.concatenate([r.u for r in records])) <= CFG.actuator.u_max_v)


def test_the_nod_mode_is_refused_with_a_reason_and_changes_nothing():
    loop = NodLoop(CFG, SimulatorDriver(CFG, plant="ideal"))
    loop.step()
    loop.halt("test")
    with pytest.raises(StateError, match=r"a nod can start only when .*; the console is halted \(test\)"):
        loop.nod()
    assert loop.state == "halted"
    loop, _ = engaged_loop()
    with pytest.raises(ValueError, match=r"nod: degrees must be in \(0, 10\] deg and times in 1..10; got 45"):
        loop.nod(degrees=45.0)
    assert loop.state == "holding" and loop.motion_status()["kind"] == "hold"


@pytest.mark.slow
@pytest.mark.realtime
def test_the_nod_mode_runs_through_the_loop_process_from_its_declaration_alone():
    lp = LoopProcess(CFG, {"kind": "simulator", "plant": "ideal", "seed": 1}, speed=10, loop_class=NodLoop)
    try:
        assert getattr(lp, NOD.name).__module__ == "server.loop_host.commands"
        lp.engage()
        wait_until(lambda: lp.state == "holding", timeout=60.0, what="engaged")
        with pytest.raises(ValueError, match="argument 'times' must be int, got float"):
            lp.nod(3.0, 2.5)
        lp.nod(degrees=2.0, times=1)
        assert lp.state == "moving"
        wait_until(lambda: lp.state == "holding", timeout=60.0, what="the nod held")
        assert lp.snapshot()["halt_reason"] is None
    finally:
        lp.close()
