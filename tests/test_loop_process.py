"""The loop in its own process (server/loop_host/process.py) behind ControlLoop's interface."""
from __future__ import annotations

import contextlib
import os
import re
import signal
import time

import pytest

from control_core.config import load_config
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import RunSpec, StateError
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset
from server.loop_host.process import LoopProcess, LoopUnavailable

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
        assert m["status"] == "done" and m["spread_max_cm"] < 0.01  # ideal plant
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


def _started(lp) -> None:
    wait_for(lambda: lp.snapshot().get("cycle", 0) > 20)


@pytest.mark.slow
def test_halt_never_waits_for_a_stopped_loop_process_and_the_stall_is_a_halt():
    """halt() only posts the request: with the loop process stopped (SIGSTOP) it returns at once
    and the proxy reads halted with its reason; the supervisor then finds the stall, kills the
    process, refuses commands (LoopUnavailable) and shows zero valves; reset starts a new
    process with the thresholds in force, and a run completes on it."""
    lp = LoopProcess(CFG, {"kind": "simulator", "plant": "ideal", "seed": 1}, speed=10)
    try:
        _started(lp)
        lp.set_thresholds(cond_halt=950.0)
        first = lp.pid
        os.kill(first, signal.SIGSTOP)
        try:
            t0 = time.perf_counter()
            lp.halt("operator halt (test)")
            elapsed = time.perf_counter() - t0
            assert elapsed < 0.05, f"halt() took {elapsed * 1e3:.1f} ms"
            assert lp.state == "halted" and lp.halt_reason == "operator halt (test)"
            wait_for(lambda: lp.failure is not None, timeout=5)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.kill(first, signal.SIGCONT)
        assert re.fullmatch(r"control loop stalled for \d+\.\d s", lp.failure), lp.failure
        assert lp.state == "halted" and lp.halt_reason == lp.failure
        snap = lp.snapshot()
        assert snap["state"] == "halted" and snap["u"] == [0.0] * 6
        t0 = time.perf_counter()
        with pytest.raises(LoopUnavailable, match="stalled"):
            lp.set_thresholds(cond_halt=900.0)
        assert time.perf_counter() - t0 < 0.5
        with pytest.raises(StateError):
            lp.start_run(RunSpec("x", preset("experiment1"), "constant"))
        lp.halt("again")  # never raises

        lp.reset()
        assert lp.pid != first and lp.failure is None and lp.state == "idle"
        assert lp.thresholds()["cond_halt"] == 950.0
        _started(lp)
        lp.start_run(RunSpec("after", preset("experiment1"), "computed_force"))
        wait_for(lambda: lp.state == "done", timeout=60)
    finally:
        lp.close()


@pytest.mark.slow
def test_a_killed_loop_process_ends_its_run_halted():
    """SIGKILL mid-run: the run's last record is a halt row with zero valves and the reason,
    its end is reported (status halted), and halts posted before a command are in force first."""
    records, ends = [], []
    lp = LoopProcess(CFG, {"kind": "simulator", "plant": "ideal", "seed": 1}, record_sink=records.append, speed=10)
    lp.on_run_end = lambda run_id, status, metrics: ends.append((run_id, status, metrics))
    try:
        _started(lp)
        lp.halt("posted first")
        with pytest.raises(StateError, match="posted first"):
            lp.start_run(RunSpec("refused", preset("experiment1"), "constant"))
        wait_for(lambda: lp.snapshot()["state"] == "halted")
        lp.reset()
        lp.start_run(RunSpec("k", preset("experiment1"), "computed_force"))
        wait_for(lambda: lp.state == "running")
        wait_for(lambda: any(r.state == "running" for r in records), timeout=2)
        os.kill(lp.pid, signal.SIGKILL)
        t0 = time.monotonic()
        wait_for(lambda: ends, timeout=2)
        assert time.monotonic() - t0 < 1.0
        reason = "control loop process died (exit -9)"
        assert lp.failure == reason and lp.state == "halted" and lp.halt_reason == reason
        last = records[-1]
        assert last.run_id == "k" and last.state == "halted" and last.halt_reason == reason
        assert not last.u.any() and not last.k.any()
        assert records[-2].state == "running" and last.cycle == records[-2].cycle + 1
        assert ends == [("k", "halted", {"status": "halted", "halt_reason": reason})]
        assert lp.run_metrics("k")["status"] == "halted"
        with pytest.raises(LoopUnavailable, match="died"):
            lp.set_payload(lp.payload)
        lp.reset()
        assert lp.state == "idle" and lp.run_id == "k"
    finally:
        lp.close()
