"""The loop's sessions (control_core/runtime/loop.py, records.py): each mode command starts one; every
cycle of it reaches ``record_sink`` with ``session`` set, the last with ``session_end``; it ends
at the next command, a run's start, a halt (the halt record is its last) or parked; the motion's
status names it. Sources: docs/API.md, "Sessions"; on the simulator (ideal plant)."""
from __future__ import annotations

import math
import re

import numpy as np

from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.model.statics import Payload
from control_core.planning.trajectory import preset

CFG = load_config()
DT = 1.0 / CFG.control.rate_hz
PARK = np.array([*CFG.motion.park_pose[:3], *(math.radians(a) for a in CFG.motion.park_pose[3:])])
ID = re.compile(r"^(park|engage|move|stream)-\d{8}T\d{6}-[0-9a-f]{6}$")


def make_loop():
    sink: list = []
    driver = SimulatorDriver(CFG, plant="ideal", payload=Payload(), initial_pose=PARK, seed=2)
    loop = ControlLoop(CFG, driver, Payload(), record_sink=sink.append)
    loop.step()
    return loop, sink


def run_until(loop, states, max_s: float) -> None:
    for _ in range(int(max_s / DT)):
        loop.step()
        if loop.state in states:
            return
    raise AssertionError(f"still {loop.state} after {max_s} s")


def of(sink, session: str) -> list:
    return [r for r in sink if r.session == session]


def test_engage_then_move_then_park_hand_every_cycle_with_its_session():
    loop, sink = make_loop()
    assert sink == []                       # no session, no run: nothing handed
    loop.engage()
    run_until(loop, ("holding",), 30.0)
    engage = loop.motion_status()["session"]
    assert ID.match(engage) and engage.startswith("engage-")
    for _ in range(20):
        loop.step()
    n_engage = len(of(sink, engage))
    loop.move(PARK + np.array([0, 0, 20.0, 0, 0, 0]))
    move = loop.motion_status()["session"]
    assert move.startswith("move-") and move != engage
    loop.step()
    recs = of(sink, engage)
    # Its last record handed again, marked as its end: no cycle of it twice but the marker.
    assert len(recs) == n_engage + 1 and recs[-1].session_end and recs[-1].cycle == recs[-2].cycle
    assert not any(r.session_end for r in recs[:-1]) and recs[-1].state == "holding"
    run_until(loop, ("holding",), 30.0)
    loop.park()
    park = loop.motion_status()["session"]
    run_until(loop, ("parked",), 60.0)
    recs = of(sink, park)
    assert recs[-1].state == "parked" and recs[-1].session_end and recs[0].state == "parking"
    cycles = [r.cycle for r in recs]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))     # every cycle, once
    before = len(sink)
    for _ in range(10):
        loop.step()
    assert len(sink) == before              # parked: the session ended, nothing more handed


def test_a_halt_record_is_the_sessions_last_and_a_run_ends_a_session():
    loop, sink = make_loop()
    loop.engage()
    for _ in range(30):
        loop.step()
    sid = loop.motion_status()["session"]
    loop.halt("operator halt")
    loop.step()
    recs = of(sink, sid)
    assert recs[-1].state == "halted" and recs[-1].session_end and recs[-1].halt_reason == "operator halt"
    loop.reset()
    loop.step()
    loop.engage()
    run_until(loop, ("holding",), 30.0)
    sid = loop.motion_status()["session"]
    loop.start_run(RunSpec("r1", preset("experiment1"), "computed_force"))
    loop.step()
    recs = of(sink, sid)
    assert recs[-1].session_end and recs[-1].run_id != "r1"
    assert [r for r in sink if r.run_id == "r1"][0].session is None     # a run's cycles are no session's
