"""No self-inflicted stalls of the real-time loop.

Nothing is imported inside a control cycle: a module imported at its first use holds the cycle
(and, through the import lock, any thread importing it) for several control periods, a stall of the
real-time schedule. Every module the cycle needs is imported with the loop; a run start, a run's
end, an engage, a stream started, fed and stopped import nothing while a cycle runs (checked in
a fresh interpreter: a module another test imported first would hide the import).

The heap built before the loop starts is frozen out of the garbage collector's scans (a full
collection of it holds the GIL for longer than a control period): the loop process does it
before its first cycle, the in-thread loop when it starts."""
from __future__ import annotations

import gc
import json
import subprocess
import sys

from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.statics import Payload
from server.loop_host.handle import ThreadedLoop
from support import REPO

SCRIPT = r'''
import json, sys
import numpy as np
from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.kinematics import Geometry
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.runtime.modes import pose_from_config

cfg = load_config()
cfg = cfg.model_copy(update={"control": cfg.control.model_copy(update={"initial_test_s": 0.2})})
payload = unbalanced_payload(Geometry.from_config(cfg))
traj = preset("experiment1")
loop = ControlLoop(cfg, SimulatorDriver(cfg, plant="ideal", payload=payload, initial_pose=traj.pose_at(0.0)),
                   payload, record_sink=lambda rec: None)
imported, states = [], []
step = loop.step

def watched_step():
    before = set(sys.modules)
    state = loop.state
    rec = step()
    new = sorted(set(sys.modules) - before)
    if new:
        imported.append([state, rec.state, new])
    if not states or states[-1] != rec.state:
        states.append(rec.state)
    return rec

def until(states_wanted, limit):
    for _ in range(limit):
        if watched_step().state in states_wanted:
            return
    raise SystemExit(f"not {states_wanted} after {limit} cycles: {loop.state} {loop.halt_reason}")

loop.step = watched_step
loop.step()
loop.start_run(RunSpec("r1", traj, "computed_force"))
until(("done",), 20000)
loop.engage()
until(("holding",), 3000)
loop.stream_start()
target = pose_from_config(cfg.motion.neutral_pose)
for i in range(50):
    target[2] += 0.01
    loop.stream_target(target.copy(), "test")
    watched_step()
loop.stream_stop()
until(("holding",), 3000)
loop.start_run(RunSpec("r2", traj, "constant"))
until(("done",), 20000)
print(json.dumps({"imported": imported, "states": states, "timing": loop.timing()["cycles"]}))
'''


def test_no_module_is_imported_inside_a_control_cycle():
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    # The sequence went through a run's end, a hold, a stream and a second run from holding.
    for state in ("initial_test", "homing", "running", "done", "moving", "holding", "streaming"):
        assert state in result["states"], result["states"]
    assert result["states"][-1] == "done"
    assert result["imported"] == [], f"modules imported inside a control cycle: {result['imported']}"


FREEZE = r'''
import gc, json
from server.loop_host.realtime import freeze_heap

class Cycle:
    pass

before = gc.get_freeze_count()
a, b = Cycle(), Cycle()
a.other, b.other = b, a
del a, b                      # cyclic garbage: collected, not frozen
keep = [Cycle() for _ in range(100)]
freeze_heap()
kept = all(gc.is_tracked(k) for k in keep)
print(json.dumps({"before": before, "after": gc.get_freeze_count(), "cycles_left": sum(
    isinstance(o, Cycle) for o in gc.get_objects(generation=2)), "kept": kept, "gen0": gc.get_count()[0]}))
'''


def test_freezing_the_heap_collects_its_garbage_then_moves_the_rest_out_of_the_scans():
    out = subprocess.run([sys.executable, "-c", FREEZE], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["before"] == 0
    assert result["after"] > 100          # the kept objects and the start-up heap are frozen
    assert result["cycles_left"] == 0     # nothing of the heap is left for a full collection to walk
    assert result["kept"]


def test_the_in_thread_loop_freezes_the_heap_when_it_starts():
    cfg = load_config()
    loop = ThreadedLoop(cfg, SimulatorDriver(cfg, plant="ideal"), Payload())
    gc.unfreeze()
    assert gc.get_freeze_count() == 0
    try:
        loop.start()
        assert gc.get_freeze_count() > 0
    finally:
        loop.close()
