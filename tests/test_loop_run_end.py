"""A run's metrics, its end as one event on its terminal record, the references it follows, and
the telemetry frame built at the server's edge from the loop's plain status."""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.kinematics import Geometry, inverse_kinematics
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.planning.reference import TrajectoryReference
from control_core.runtime.metrics import LOOP_FIELDS, RunMetrics
from control_core.runtime.scheduler import LogThrottle, Scheduler, Timing
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset
from server.api.telemetry_frame import telemetry_frame

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
#: The telemetry frame's fields (docs/API.md websocket shape plus the console's own).
FRAME_FIELDS = {"t", "state", "xi", "r", "u", "k", "f", "pose", "cond", "warnings", "loop", "run_id", "halt_reason",
                "margins", "pose_cmd", "payload", "cond_halt", "cycle", "motion"}


def make_loop(records=None):
    payload = unbalanced_payload(GEOM)
    traj = preset("experiment1")
    drv = SimulatorDriver(CFG, plant="ideal", payload=payload, initial_pose=traj.pose_at(0.0), seed=2)
    return ControlLoop(CFG, drv, payload, record_sink=None if records is None else records.append), drv, traj


def test_metrics_accumulate_maxima_by_hand():
    m = RunMetrics()
    pose = np.array([1.0, 2.0, 80.0, 0.01, 0.0, 0.0])
    m.add_running(pose, pose - np.array([0.1, -0.2, 0.0, 0.0, math.radians(0.5), 0.0]),
                  np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), np.array([1.5, 2.0, 3.0, 4.0, 5.0, 6.0]), 120.0, 2)
    m.add_running(pose, pose, np.zeros(6), np.zeros(6), 110.0, 0)
    assert m.cycles_running == 2 and m.warnings == 2 and m.cond_max == 120.0
    assert m.spread_max == pytest.approx(4.5) and m.max_link_error == pytest.approx(0.5)
    assert m.max_abs_error == pytest.approx([0.1, 0.2, 0.0, 0.0, 0.5, 0.0])
    doc = m.result("halted", "why", {"controller": "constant", "gain": 1.8, "tau": None}, "gyro", 10,
                   {k: 0.0 for k in LOOP_FIELDS})
    assert doc["halt_reason"] == "why" and doc["max_abs_error"]["beta"] == pytest.approx(0.5)
    assert m.result("done", "why", {"controller": "constant", "gain": 1.8, "tau": None}, "gyro", 10,
                    {k: 0.0 for k in LOOP_FIELDS})["halt_reason"] is None


def test_the_terminal_record_carries_the_run_end_and_no_other_record_does():
    records: list = []
    loop, _, traj = make_loop(records)
    ends = []
    loop.on_run_end = lambda *a: ends.append(a)
    loop.step()
    loop.start_run(RunSpec("r", traj, "computed_force"))
    while loop.state not in ("done", "halted"):
        loop.step()
    assert records[-1].state == "done" and all(r.run_end is None for r in records[:-1])
    end = records[-1].run_end
    assert end.run_id == "r" and end.status == "done" and end.halt_reason is None
    assert end.metrics == loop.run_metrics("r") and end.metrics["cycles_running"] > 0
    assert ends == [("r", "done", end.metrics)]


def test_a_halted_run_ends_with_its_reason_on_the_halt_record():
    records: list = []
    loop, _, traj = make_loop(records)
    loop.step()
    loop.start_run(RunSpec("h", traj, "constant", gain=1.8))
    for _ in range(300):
        loop.step()
    loop.halt("operator halt (test)")
    loop.step()
    last = records[-1]
    assert last.state == "halted" and last.run_end.status == "halted"
    assert last.run_end.halt_reason == "operator halt (test)" == last.run_end.metrics["halt_reason"]
    assert last.run_end.metrics["controller"] == "constant" and last.run_end.metrics["tau"] is None


def test_the_reference_table_is_the_trajectory_cycle_by_cycle():
    traj = preset("experiment2")
    table = TrajectoryReference(traj, GEOM, CFG.links.retracted_length_cm, DT)
    direct = TrajectoryReference(traj, GEOM, CFG.links.retracted_length_cm, DT, max_periods=10)
    assert table.tabulated and not direct.tabulated
    n_end = int(math.floor(traj.duration / DT + 1e-9))
    for n in list(range(0, n_end + 1, 37)) + [n_end, n_end + 1, n_end + 500]:
        pose, r = table.at(n)
        pose2, r2 = direct.at(n)
        expect = traj.pose_at(min(n * DT, traj.duration))
        np.testing.assert_allclose(pose, expect, atol=1e-12)
        np.testing.assert_allclose(pose2, expect, atol=1e-12)
        np.testing.assert_allclose(r, inverse_kinematics(GEOM, expect) - CFG.links.retracted_length_cm, atol=1e-9)
        np.testing.assert_allclose(r2, r, atol=1e-9)
    with pytest.raises(ValueError):
        table.at(3)[0][0] = 1.0   # shared by the records: read-only


def test_the_telemetry_frame_has_the_api_fields_before_and_after_a_cycle():
    loop, _, traj = make_loop()
    before = telemetry_frame(loop.status())
    assert set(before) == FRAME_FIELDS and before["state"] == "idle" and before["cycle"] == 0
    assert before["motion"] is None and before["pose_cmd"] is None
    loop.step()
    loop.start_run(RunSpec("t", traj))
    rec = loop.step()
    frame = telemetry_frame(loop.status())
    assert set(frame) == FRAME_FIELDS and frame["cycle"] == rec.cycle and frame["state"] == "initial_test"
    assert frame["run_id"] == "t" and frame["xi"] == rec.xi.tolist() and frame["pose"]["z"] == rec.pose[2]
    assert frame["loop"].keys() == {"period_ms", "jitter_ms_p99", "overruns"}


@pytest.mark.timing
def test_the_scheduler_runs_the_cycles_and_counts_an_overrun_without_bursting():
    timing = Timing()
    sched = Scheduler(0.005, timing)
    calls = []

    def step():
        calls.append(time.perf_counter())
        if len(calls) == 3:
            time.sleep(0.02)   # four periods: the next cycle starts late, an overrun

    sched.run(threading.Event(), step, lambda: False, max_cycles=12)
    assert timing.overruns >= 1 and sched.wall_period is None
    # the missed deadlines are skipped: fewer than 12 calls, and no two calls right after the late one
    assert len(calls) < 12 and calls[3] - calls[2] >= 0.02
    assert timing.summary(0.005)["cycles"] == len(calls)


def test_the_log_throttle_summarises_repeats():
    throttle = LogThrottle(interval_s=0.05)
    assert throttle.check("k") == 0 and throttle.check("k") is None
    time.sleep(0.06)
    assert throttle.check("k") == 2
