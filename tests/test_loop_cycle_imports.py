"""Nothing of the loop is imported inside a control cycle: a module imported at its first use
holds the cycle (and, through the import lock, any thread importing it) for tens of
milliseconds, a stall of the real-time schedule. Every module the cycle needs is imported with
the loop; a run start, a run's end, an engage, a stream started, fed and stopped import nothing
while a cycle runs.

Checked in a fresh interpreter (a module another test imported first would hide the import)."""
from __future__ import annotations

import json
import subprocess
import sys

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
