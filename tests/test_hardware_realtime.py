"""The hardware path in real time: the loop paced by a free-running I/O unit emulator over UDP
on loopback ("the same run through the emulator over UDP gives the same result as
in-process within noise"; the loop starts each cycle when the unit's frame arrives)."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.udp.emulator import Emulator
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.hardware.udp import UdpHardwareDriver
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset

KEY = b"shared key of the test I/O link"
BASE = load_config()
CFG = BASE.model_copy(update={
    "control": BASE.control.model_copy(update={"initial_test_s": 0.3, "homing_min_s": 0.3}),
    # The emulator shares this process (and its GIL) with the loop at normal priority: on a busy
    # machine the loop is late by more than the stall limit now and then; tests/test_stall.py
    # tests stall detection itself.
    "safety": BASE.safety.model_copy(update={"stall_s": 0.5})})


def realtime() -> bool:
    """SCHED_FIFO 10 for the calling thread when permitted, as `serve` and `emulator` ask."""
    import os
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return True
    except (AttributeError, OSError):
        return False


@pytest.mark.slow
def test_experiment1_in_real_time_through_the_free_running_emulator():
    payload = unbalanced_payload(Geometry.from_config(CFG))
    traj = preset("experiment1")
    emu = Emulator(CFG, SimulatorDriver(CFG, plant="ideal", payload=payload, initial_pose=traj.pose_at(0.0)),
                   # The unit's watchdog at 250 ms instead of 50: on a shared, loaded test machine a
                   # normal-priority loop thread can stall for tens of ms, which on the platform is
                   # (rightly) a halt; this test is about the run, not about the machine's load.
                   port=0, key=KEY, watchdog_s=0.25, thread_init=realtime).start()
    records = []
    stop = threading.Event()
    try:
        with UdpHardwareDriver.from_config(CFG, emu.url, timeout=0.05, key=KEY) as drv:
            loop = ControlLoop(CFG, drv, payload, record_sink=records.append)
            def run():
                realtime()
                loop.run_realtime(stop, max_cycles=1500)

            th = threading.Thread(target=run)
            th.start()
            try:
                for _ in range(200):
                    if loop.latest() is not None:
                        break
                    threading.Event().wait(0.01)
                loop.start_run(RunSpec("hw", traj, "computed_force"))
                for _ in range(1200):
                    if loop.state in ("done", "halted"):
                        break
                    threading.Event().wait(0.01)
            finally:
                stop.set()
                th.join(5)
            stats = drv.stats()
        assert loop.state == "done", loop.halt_reason
        m = loop.run_metrics("hw")
        # Ideal plant, computed-force gain: the links stay together (< 0.01 cm in process; over
        # a real socket a cycle may occasionally see a frame a period late).
        assert m["spread_max_cm"] < 0.01
        assert stats["timeouts"] <= 2 and stats["lost"] <= 2
        timing = loop.timing()
        # 30 initial test + the homing + 601 running cycles. A frame of the free-running unit that
        # comes more than 1.5 periods after the previous one counts as an overrun: a few on a
        # shared machine; the run's own result above is what must hold.
        assert timing["cycles"] >= 661 and timing["overruns"] <= 10
        running = [r for r in records if r.state == "running"]
        assert len(running) == 601
        # The platform reached the end of the trajectory: z = 95 cm gives l = 101.86 cm (paper).
        assert np.allclose(running[-1].xi + 74.68, 101.86, atol=0.2)
    finally:
        emu.stop()
