"""The sensor fault matrix: each fault injected through the simulator driver
(`SimulatorDriver.inject`) mid-run on the realistic plant halts the run within one cycle (a
stuck LVDT: within `safety.stuck_sensor_s`) with a reason naming the channel, the valves
zero from the halt cycle on, and the run's data kept: the log holds every cycle up to the halt
cycle (its last row), the run record is closed as halted with the reason and its metrics.

Run with ``-s`` to print the matrix (fault, injection, cycles to halt, reason).
"""
from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.sim.driver import FAULT_KINDS, SimulatorDriver
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import LOG_COLUMNS, ControlLoop, RunSpec
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset
from server.persistence import RecordQueue, RunLogWriter, Store

BASE = load_config()
CFG = BASE.model_copy(update={"control": BASE.control.model_copy(update={"initial_test_s": 0.3})})
GEOM = Geometry.from_config(CFG)
STATE = LOG_COLUMNS.index("state")

#: (fault kind, channel, value, expected reason part, cycles allowed)
MATRIX = [
    ("lvdt_dropout", 3, None, "LVDT 3 jumped", 1),
    ("lvdt_stuck", 5, None, "LVDT 5 stuck", round(CFG.safety.stuck_sensor_s * CFG.control.rate_hz) + 1),
    ("lvdt_jump", 2, 2.0, "LVDT 2 jumped", 1),
    ("lvdt_jump", 6, -1.0, "LVDT 6 jumped", 1),
    ("lvdt_range", 4, None, "link 4 length", 1),
    ("gyro_saturation", "Q", None, "gyro Q saturated", 1),
    ("gyro_saturation", "P", -1, "gyro P saturated", 1),
    ("gyro_bias", "R", 20.0, "gyro R jumped", 1),
    ("gyro_bias", "P", -12.0, "gyro P jumped", 1),
] + [("nan", i, None, f"LVDT {i} reads a non-finite value", 1) for i in range(1, 7)] \
  + [("nan", axis, None, f"gyro {axis} reads a non-finite value", 1) for axis in "PQR"]


def _setup(tmp_path):
    payload = unbalanced_payload(GEOM)
    drv = SimulatorDriver(CFG, plant="realistic", payload=payload,
                          initial_pose=np.array([0.0, 0.0, 65.0, 0.0, 0.0, 0.0]), seed=5)
    store = Store(tmp_path)
    records = RecordQueue()
    loop = ControlLoop(CFG, drv, payload, record_sink=records)
    writer = RunLogWriter(store, LOG_COLUMNS, metrics_for=loop.run_metrics, halt_reason=lambda: loop.halt_reason,
                          records=records)
    writer.start()
    return loop, drv, store, writer


@pytest.mark.parametrize("kind,link,value,reason,allowed", MATRIX,
                         ids=[f"{k}-{c}" + ("" if v is None else f"={v:g}") for k, c, v, _, _ in MATRIX])
def test_each_sensor_fault_halts_with_its_reason_valves_zero_data_kept(tmp_path, kind, link, value, reason, allowed):
    loop, drv, store, writer = _setup(tmp_path)
    try:
        loop.step()
        store.add_run("r", "t", {})
        loop.start_run(RunSpec("r", preset("experiment1"), "computed_force"))
        n = 0
        while True:  # 1.5 s into the running phase: every link is off its end stop
            rec = loop.step()
            n += 1
            assert rec.state in ("initial_test", "homing", "running") and n < 2000, (rec.state, loop.halt_reason)
            if rec.state == "running" and rec.t >= 1.5:
                break
        cycles_before = rec.cycle
        drv.inject(kind, link, value)
        for cycles in range(1, allowed + 1):
            rec = loop.step()
            if rec.state == "halted":
                break
        assert rec.state == "halted", f"not halted {allowed} cycle(s) after the fault ({loop.halt_reason})"
        assert reason in loop.halt_reason, loop.halt_reason
        # Valves zero: the halt cycle commands zero and the driver holds zero; and stays so.
        assert np.all(rec.u == 0.0) and np.all(drv.valves == 0.0)
        for _ in range(5):
            assert np.all(loop.step().u == 0.0) and np.all(drv.valves == 0.0)
        assert writer.drain()
        # Data kept: every cycle of the run logged up to the halt cycle, the run closed.
        run = store.get_run("r")
        assert run["status"] == "halted" and run["halt_reason"] == loop.halt_reason
        assert run["metrics"]["status"] == "halted" and run["ended"] is not None
        rows = list(csv.reader(io.StringIO(store.log_path("r").read_text())))
        assert tuple(rows[0]) == LOG_COLUMNS
        assert rows[-1][STATE] == "halted" and [r[STATE] for r in rows[1:]].count("halted") == 1
        assert all(float(v) == 0.0 for v in rows[-1][LOG_COLUMNS.index("u1_V"):LOG_COLUMNS.index("u6_V") + 1])
        assert len(rows) - 1 == rec.cycle - 1  # every cycle from the run's first (cycle 2) to the halt cycle
        print(f"\nFAULT | {kind} {link}{'' if value is None else f' value {value:g}'} | "
              f"{rec.cycle - cycles_before} cycle(s) | {loop.halt_reason}")
        # The fault persists (a broken sensor): reset does not clear it, clear_faults() does. A
        # reading that is wrong at rest halts again at once; a jump or a stuck reading shows only
        # when it changes or the link is driven again.
        loop.reset()
        at_rest = kind in ("nan", "lvdt_range", "gyro_saturation")
        assert loop.step().state == ("halted" if at_rest else "idle"), loop.halt_reason
        drv.clear_faults()
        if not at_rest and kind != "gyro_bias":
            # The reading coming back is itself a jump (a sensor that recovers is suspect too).
            assert loop.step().state == "halted" and "jumped" in loop.halt_reason, loop.halt_reason
        if loop.state == "halted":
            loop.reset()
        assert all(loop.step().state == "idle" for _ in range(3)), loop.halt_reason
    finally:
        writer.stop()
        store.close()


def test_every_fault_kind_is_in_the_matrix():
    assert {k for k, *_ in MATRIX} == set(FAULT_KINDS)


@pytest.mark.parametrize("bad", [("lvdt_jump", 0, None), ("lvdt_jump", 7, None), ("lvdt_jump", "Q", None),
                                 ("gyro_bias", "X", None), ("gyro_bias", 4, None), ("nan", True, None),
                                 ("gyro_bias", "P", float("nan")), ("melt", 1, None)])
def test_inject_refuses_bad_arguments_and_injects_nothing(bad):
    drv = SimulatorDriver(CFG, plant="ideal")
    with pytest.raises(ValueError):
        drv.inject(*bad)
    assert drv.faults == {}
    lv, gv = drv.plant.sensors()
    frame = drv.read()
    assert np.all(np.isfinite(frame.lvdt_v)) and np.all(np.isfinite(frame.gyro_v))


@pytest.mark.slow
@pytest.mark.parametrize("experiment,controller,gain", [("experiment1", "computed_force", 1.8),
                                                        ("experiment2", "computed_force", 1.8),
                                                        ("experiment2", "constant", 9.0)])
def test_no_false_alarm_from_the_jump_checks_on_whole_runs(experiment, controller, gain):
    """The jump checks never fire on a healthy realistic plant (noise, ADC counts, valve lag),
    even with a constant gain five times k*."""
    payload = unbalanced_payload(GEOM)
    traj = preset(experiment)
    drv = SimulatorDriver(CFG, plant="realistic", payload=payload, initial_pose=np.array([0.0, 0.0, 65.0, 0, 0, 0]),
                          seed=7)
    loop = ControlLoop(CFG, drv, payload)
    loop.step()
    loop.start_run(RunSpec("r", traj, controller, gain=gain))
    for _ in range(3000):
        if loop.step().state in ("done", "halted"):
            break
    assert loop.state == "done", loop.halt_reason
