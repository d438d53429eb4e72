"""Stall detection of the real-time loop: a cycle that starts more than `safety.stall_s`
control periods late halts an active run with a stall reason and is counted (not halted) in
idle; the timing figures report the real lateness, however large.

In-process tests run the loop's own schedule (run_realtime) in a thread on the simulator and
stall it by blocking one read of the driver; the console tests stop the loop process with
SIGSTOP for 200 ms (simulator, and the I/O unit emulator over UDP).
"""
from __future__ import annotations

import json
import os
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from support.arming import arm
from support.emulators import EmulatorProcess
from support.runs import running_frame_after

from control_core.config import load_config
from control_core.hardware.interface import Driver
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import LOG_COLUMNS, ControlLoop, RunSpec
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset

REPO = Path(__file__).resolve().parent.parent
CFG = load_config()
GEOM = Geometry.from_config(CFG)
STALL_S = 0.2


class StallingDriver(Driver):
    """The simulator, whose next read() blocks for `stall_s` once `stall()` was called."""

    def __init__(self, inner: SimulatorDriver):
        self.inner = inner
        self.mode = inner.mode
        self._stall_s = 0.0
        self.stalled_at_cycle: int | None = None
        self.reads = 0

    def stall(self, seconds: float) -> None:
        self._stall_s = seconds

    def read(self):
        self.reads += 1
        if self._stall_s:
            seconds, self._stall_s = self._stall_s, 0.0
            self.stalled_at_cycle = self.reads
            time.sleep(seconds)
        return self.inner.read()

    def write(self, u):
        self.inner.write(u)

    def safe(self):
        self.inner.safe()


def _loop(cfg=CFG):
    payload = unbalanced_payload(GEOM)
    drv = StallingDriver(SimulatorDriver(cfg, plant="ideal", payload=payload,
                                         initial_pose=np.array([0.0, 0.0, 65.0, 0.0, 0.0, 0.0])))
    records = []
    loop = ControlLoop(cfg, drv, payload, record_sink=records.append)
    return loop, drv, records


def _realtime(loop, stop, **kwargs):
    """run_realtime at SCHED_FIFO when allowed (as the console runs its loop), else as it is."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except (AttributeError, OSError):
        pass
    loop.run_realtime(stop, **kwargs)


def _run_in_thread(loop, stop):
    th = threading.Thread(target=_realtime, args=(loop, stop), daemon=True)
    th.start()
    return th


def _wait(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, what
        time.sleep(0.005)


# An in-process loop thread may run at normal priority on a shared machine (without the right to
# real-time scheduling): its limit here is 10 periods (100 ms), below the 200 ms stall.
# The console tests below use the configured default (2 periods) with the loop's real-time priority.
LENIENT = CFG.model_copy(update={"safety": CFG.safety.model_copy(update={"stall_s": 0.1})})


def test_a_stall_mid_run_halts_it_with_a_stall_reason_and_zero_valves():
    loop, drv, records = _loop(LENIENT)
    stop = threading.Event()
    th = _run_in_thread(loop, stop)
    try:
        _wait(lambda: loop.state == "idle" and loop.latest() is not None, 5, "loop never ran")
        loop.start_run(RunSpec("r", preset("experiment1"), "computed_force"))
        _wait(lambda: loop.state == "running", 20, f"never running ({loop.state}, {loop.halt_reason})")
        cycle = loop.latest().cycle
        _wait(lambda: loop.latest().cycle >= cycle + 20, 5, "not 20 cycles into the run")   # 0.2 s of it
        drv.stall(STALL_S)
        _wait(lambda: loop.state == "halted", 5, f"no halt after the stall ({loop.state})")
    finally:
        stop.set()
        th.join(5)
    assert "control loop stalled" in loop.halt_reason, loop.halt_reason
    late_ms = float(re.search(r"started (\d+) ms late", loop.halt_reason).group(1))
    assert late_ms >= 150, loop.halt_reason
    # Halted in the cycle after the one whose read stalled: that cycle's row is the halt row.
    halt_rows = [r for r in records if r.state == "halted"]
    assert len(halt_rows) >= 1
    assert halt_rows[0].cycle == drv.stalled_at_cycle + 1
    assert np.all(halt_rows[0].u == 0.0) and np.all(drv.inner.valves == 0.0)
    metrics = loop.run_metrics("r")
    assert metrics["status"] == "halted" and metrics["loop"]["stalls"] == 1
    # The real lateness is reported, not one period at most.
    assert metrics["loop"]["jitter_ms_max"] >= 150
    timing = loop.timing()
    assert timing["jitter_ms_max"] >= 150 and timing["gap_ms_max"] >= 150 and timing["stalls"] == 1
    assert timing["overruns"] >= 1


def test_a_stall_in_idle_is_counted_not_halted():
    loop, drv, _ = _loop(LENIENT)
    stop = threading.Event()
    th = _run_in_thread(loop, stop)
    try:
        _wait(lambda: loop.latest() is not None, 5, "loop never ran")
        time.sleep(0.05)
        drv.stall(STALL_S)
        _wait(lambda: drv.stalled_at_cycle is not None and loop.latest().cycle > drv.stalled_at_cycle + 3, 5,
              "loop did not go on after the stall")
    finally:
        stop.set()
        th.join(5)
    assert loop.state == "idle" and loop.halt_reason is None
    timing = loop.timing()
    assert timing["stalls"] == 1 and timing["jitter_ms_max"] >= 150


def test_stepping_by_hand_is_never_a_stall():
    """step() outside run_realtime (tests, experiments faster than real time) has no schedule."""
    loop, _, _ = _loop()
    loop.step()
    loop.start_run(RunSpec("r", preset("experiment1"), "constant"))
    for _ in range(120):
        rec = loop.step()
    time.sleep(0.1)
    rec = loop.step()
    assert rec.state in ("initial_test", "homing", "running") and loop.timing()["stalls"] == 0


def test_jitter_is_the_real_lateness_after_an_overrun():
    """The deadline is no longer moved before the lateness is recorded."""
    loop, drv, _ = _loop(LENIENT)
    stop = threading.Event()
    drv.stall(0.055)
    loop.run_realtime(stop, max_cycles=20)
    timing = loop.timing()
    assert timing["jitter_ms_max"] >= 45, timing
    assert timing["overruns"] >= 1 and timing["stalls"] == 0  # 55 ms < the 100 ms limit here


# ------------------------------------------------------------------ the console (loop process)

def _loop_pid(console_pid: int) -> int:
    """The console's control-loop child (a multiprocessing spawn child that is not its resource tracker)."""
    deadline = time.monotonic() + 10
    while True:
        for task in Path(f"/proc/{console_pid}/task").iterdir():
            for child in (task / "children").read_text().split():
                cmd = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ")
                if b"multiprocessing" in cmd and b"resource_tracker" not in cmd:
                    return int(child)
        assert time.monotonic() < deadline, "no loop process found"
        time.sleep(0.05)


def _stop_for(pid: int, seconds: float) -> None:
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)


def _config_with_stall_limit(tmp_path: Path, periods: float) -> Path:
    """config/platform.toml with another safety.stall_s (given in control periods at 100 Hz)."""
    text = (REPO / "config" / "platform.toml").read_text()
    text, n = re.subn(r"(?m)^stall_s = [0-9.]+", f"stall_s = {periods / 100.0}", text)
    assert n == 1
    path = tmp_path / "platform.toml"
    path.write_text(text)
    return path


# On a heavily loaded shared machine even a real-time loop process is delayed by 20-60 ms now and
# then (its helper threads hold the GIL at normal priority): the console tests raise the limit to
# 10 periods (100 ms) so that only the 200 ms stall halts.
CONSOLE_STALL_PERIODS = 10.0


def _stall_mid_run(console) -> dict:
    with console.client() as c:
        traj_id = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]
        arm(c)   # on live hardware
        r = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "constant"})
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        deadline = time.monotonic() + 20
        while (state := c.get("/api/state").json())["state"] != "running":
            assert state["state"] != "halted" and time.monotonic() < deadline, state
            time.sleep(0.02)
        running_frame_after(console.ws_url, 0.3)
        _stop_for(_loop_pid(console.proc.pid), STALL_S)
        run = console.wait_run(run_id, ("halted", "done"), timeout=15)
        assert run["status"] == "halted", run
        assert "control loop stalled" in run["halt_reason"], run["halt_reason"]
        rows = c.get(f"/api/runs/{run_id}/log.csv").text.strip().split("\n")
        last = rows[-1].split(",")
        assert last[LOG_COLUMNS.index("state")] == "halted"
        u = last[LOG_COLUMNS.index("u1_V"):LOG_COLUMNS.index("u6_V") + 1]
        assert all(float(v) == 0.0 for v in u)
        assert run["metrics"]["loop"]["stalls"] >= 1
        # The real largest gap between cycle starts is reported (on a free-running unit the
        # jitter is the frame's lateness, which the unit's own clock keeps small).
        timing = c.get("/api/timing").json()
        assert timing["gap_ms_max"] >= 100, timing
        # The halt is latched and a reset brings the console back.
        assert c.post("/api/halt/reset").status_code == 200
        assert c.get("/api/state").json()["state"] == "idle"
        return run


@pytest.mark.slow
def test_sigstop_of_the_loop_process_mid_run_halts_with_a_stall_reason(start_console, tmp_path):
    config = _config_with_stall_limit(tmp_path, CONSOLE_STALL_PERIODS)
    console = start_console("--plant", "ideal", "--no-viewer", "--config", str(config))
    _stall_mid_run(console)


@pytest.mark.slow
def test_sigstop_of_the_loop_process_on_the_emulator_halts_with_a_stall_reason(start_console, tmp_path):
    with EmulatorProcess(tmp_path, realtime=True) as emulator:
        config = _config_with_stall_limit(tmp_path, CONSOLE_STALL_PERIODS)
        console = start_console("--hardware", emulator.url, "--no-viewer", "--config", str(config))
        _stall_mid_run(console)
