"""The fault matrix of the I/O link: a run through a loopback proxy that loses, delays, duplicates
or reorders datagrams (both directions, seeded) at 1 % and 10 %, with a free-running emulated
unit and the product's own timeouts. Each case is either tolerated as docs/PROTOCOL.md says (the
run completes) or halts at the stated count with a named reason, and the valves end at zero.
The unit and the impaired link run in a process of their own, as the unit is a box of its own."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from support.wait import wait_until

from control_core.config import load_config
from control_core.hardware.udp.emulator import Emulator
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.hardware.udp import UdpHardwareDriver
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.model.statics import Payload
from control_core.planning.trajectory import Trajectory


KEY = b"shared key of the test I/O link"
BASE = load_config()
CFG = BASE.model_copy(update={"control": BASE.control.model_copy(update={"initial_test_s": 0.2, "homing_min_s": 0.3})})
# 1 s up by 5 cm from Experiment 1's start pose: ~150 cycles with the initial test and homing.
MOVE = Trajectory("short move", np.array([0.0, 1.0]),
                  np.array([[0, 0, 65.0, 0, 0, 0], [0, 0, 70.0, 0, 0, 0]]))

# The halts the link may cause, each at its stated count (docs/PROTOCOL.md, "Link impairment").
NAMED = ("lost I/O frames: 3 cycles without a sensor frame",
         "lost I/O frames: 3 consecutive frames missing",
         "has not applied the last 4 commands",
         "I/O unit watchdog tripped")
# Tolerated (the run completes): a duplicate is discarded, a reordered frame is one frame lost
# without a wait, and at 1 % a loss or a 25 ms delay is one missing frame, held over. At 10 %, a
# loss or delay hits three frames in a row about once in 1000 cycles: the run may halt.
TOLERATED = {("loss", 0.01), ("delay", 0.01), ("duplicate", 0.01), ("duplicate", 0.10),
             ("reorder", 0.01), ("reorder", 0.10)}


def realtime() -> bool:
    """SCHED_FIFO 10 for the calling thread when permitted (as `serve` and `emulator` ask)."""
    import os
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return True
    except (AttributeError, OSError):
        return False


def unit_process(kind, rate, seed, ports, done, result) -> None:
    """The emulated unit and the impaired link in a process of their own (as the unit is a box of
    its own): reports the proxy's port, runs until `done`, then reports valves and counts."""
    import sys
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from support.linkproxy import LinkProxy as Proxy

    emu = Emulator(CFG, SimulatorDriver(CFG, plant="ideal", payload=Payload(), initial_pose=MOVE.pose_at(0.0)),
                   port=0, key=KEY, thread_init=realtime).start()
    proxy = Proxy(emu.port, kind=kind, rate=rate, delay_s=0.025, seed=seed, thread_init=realtime)
    ports.put((proxy.port, bool(emu.thread_init_result)))
    done.wait(30)
    result.put({"valves": emu.valves.tolist(), "impaired": dict(proxy.impaired), "link": emu.link_stats()})
    proxy.stop()
    emu.stop()


@pytest.mark.slow
@pytest.mark.parametrize("rate", [0.01, 0.10])
@pytest.mark.parametrize("kind", ["loss", "delay", "duplicate", "reorder"])
def test_link_impairment_is_tolerated_or_halts_with_a_named_reason(kind, rate):
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    ports, result, done = ctx.Queue(), ctx.Queue(), ctx.Event()
    child = ctx.Process(target=unit_process, args=(kind, rate, 7, ports, done, result), daemon=True)
    child.start()
    stop = threading.Event()
    th = None
    try:
        port, unit_rt = ports.get(timeout=60)
        drv = UdpHardwareDriver.from_config(CFG, f"udp://127.0.0.1:{port}", key=KEY)
        loop = ControlLoop(CFG, drv, Payload())

        loop_rt = []

        def run():
            loop_rt.append(realtime())
            loop.run_realtime(stop, max_cycles=400)

        th = threading.Thread(target=run, daemon=True)
        th.start()
        end = time.monotonic() + 5
        while loop.latest() is None and time.monotonic() < end:
            time.sleep(0.01)
        if loop.state == "idle":
            loop.start_run(RunSpec("m", MOVE, "constant"))
        while loop.state not in ("done", "halted") and time.monotonic() < end + 5:
            time.sleep(0.01)
        state, reason = loop.state, loop.halt_reason
        cycle = loop.latest().cycle              # a few cycles of the latched state
        wait_until(lambda: loop.latest().cycle >= cycle + 5, timeout=5, what="five cycles of the latched state")
        stop.set()
        th.join(5)
        ls = drv.link_stats()
        drv.close()
        done.set()
        unit = result.get(timeout=10)
    finally:
        stop.set()
        done.set()
        child.join(10)
        if child.is_alive():
            child.kill()
    print(f"{kind} {rate:.0%}: {state} {reason or ''} impaired={unit['impaired'][kind]} link={ls}")
    assert state in ("done", "halted"), state
    if (kind, rate) in TOLERATED and unit_rt and loop_rt == [True]:
        # With real-time priority for the unit and the loop, as the product runs them.
        assert state == "done", (kind, rate, reason, ls)
    if state == "halted":
        # A halt is one of the link's named halts, at its stated count. (A tolerated case may
        # still halt this way when the test machine itself stalls the unit or the loop: a
        # missing frame is missing whatever the cause.)
        assert any(name in reason for name in NAMED), (kind, rate, reason, ls)
    assert unit["valves"] == [0.0] * 6
    if kind == "duplicate" and rate == 0.10:
        assert ls["duplicates"] > 0 or unit["link"]["duplicates"] > 0
    if kind == "reorder" and rate == 0.10:
        assert ls["out_of_order"] > 0 or unit["link"]["replayed"] > 0
