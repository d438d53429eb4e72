"""Experiment 1 through the Modbus emulator on loopback gives the in-process result within the
quantisation of 16-bit registers, in lockstep and in real time.

The bound. One count is Q = 10 V / 32767 = 0.305 mV. An LVDT reading (0.2 V/cm) is rounded to
the nearest count: |ε| <= q_s/2 with q_s = Q / 0.2 V/cm = 1.53e-3 cm. A valve command is rounded
too: |η| <= Q/2. The ideal plant moves each link at a speed g·u within a period, so with the
loop's u = k(r − y) the deviation e of the true length from the in-process one follows
e' = (1 − a) e − a ε + Δt g η with a = Δt g k, hence |e| <= q_s/2 + Q/(2k); the measured lengths
the loop logs then differ by at most B = q_s + Q/(2 k_min) (k_min the smallest gain of the run;
B = 1.61e-3 cm at k = 1.8 V/cm), the largest spread by at most 2B and the largest link error by
at most B. In-process the ideal plant's sensors are exact, so this is the whole difference.
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from support.emulators import EmulatorProcess, realtime_threads

from control_core.config import MODBUS_V_PER_COUNT, config_from_dict, load_config
from control_core.hardware.modbus.driver import ModbusTcpDriver
from control_core.hardware.modbus.emulator import ModbusEmulator
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.paper_experiments import analyse, run_controller
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import ControlLoop, RunSpec, default_tau
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset

REPO = Path(__file__).resolve().parent.parent
BASE = load_config()
_data = BASE.model_dump()
_data["hardware"]["modbus"]["timeout_ms"] = 1000.0   # a shared machine: no timeout fault by load
CFG = config_from_dict(_data)
GEOM = Geometry.from_config(CFG)
TRAJ = preset("experiment1")
PAYLOAD = unbalanced_payload(GEOM)
TAU = default_tau(CFG, GEOM, TRAJ, PAYLOAD)
Q = MODBUS_V_PER_COUNT
Q_S = Q / CFG.sensors.lvdt_v_per_cm          # cm per LVDT count


def bound_cm(records) -> float:
    """B = q_s + Q / (2 k_min) over the driven cycles, cm."""
    k = np.array([r.k for r in records if r.state in ("homing", "running")])
    return Q_S + Q / (2.0 * float(k[k > 0].min()))


def compare(ref, recs, tau):
    """Per-cycle measured ξ and the report's figures of merit, in-process vs through Modbus."""
    assert [r.state for r in recs] == [r.state for r in ref.records]
    b = bound_cm(ref.records)
    dxi = float(np.max(np.abs(np.array([r.xi for r in ref.records]) - np.array([r.xi for r in recs]))))
    xi, xr = np.array([r.xi for r in recs if r.state == "running"]), np.array([r.r for r in recs if r.state == "running"])
    xi0 = np.array([r.xi for r in ref.records if r.state == "running"])
    spread = float((xi.max(axis=1) - xi.min(axis=1)).max())
    spread0 = float((xi0.max(axis=1) - xi0.min(axis=1)).max())
    link_err, link_err0 = float(np.abs(xr - xi).max()), float(np.abs(xr - xi0).max())
    return b, dxi, abs(spread - spread0), abs(link_err - link_err0)


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["constant", "computed_force"])
def test_experiment1_in_lockstep_equals_in_process_within_16_bit_quantisation(controller):
    tau = TAU if controller == "computed_force" else None
    ref = run_controller(CFG, TRAJ, PAYLOAD, controller, "ideal", tau=tau)
    plant = SimulatorDriver(CFG, plant="ideal", payload=PAYLOAD, initial_pose=TRAJ.pose_at(0.0))
    emu = ModbusEmulator(CFG, plant, port=0, lockstep=True, watchdog_s=1.0).start()
    try:
        with ModbusTcpDriver.from_config(CFG, "127.0.0.1", emu.port) as drv:
            run = run_controller(CFG, TRAJ, PAYLOAD, controller, "ideal", tau=tau, driver=drv,
                                 truth_of=emu.truth_at_read)
    finally:
        emu.stop()
    assert ref.status == run.status == "done", run.halt_reason
    b, dxi, dspread, dlink = compare(ref, run.records, tau)
    assert dxi <= b and dspread <= 2 * b and dlink <= b, (b, dxi, dspread, dlink)
    assert b < 1.7e-3
    # The report's figures (the analysis of the paper) agree to the same bound.
    a0 = analyse(CFG, GEOM, TRAJ, ref, TAU)
    a1 = analyse(CFG, GEOM, TRAJ, run, TAU)
    assert abs(a0["spread_max_cm"] - a1["spread_max_cm"]) <= 2 * b
    assert abs(a0["max_abs_link_error_cm"] - a1["max_abs_link_error_cm"]) <= b
    # The true states (the plant behind the unit) stay within |e| <= q_s/2 + Q/(2 k_min).
    t0 = np.array([t["xi"] for t in ref.truth])
    t1 = np.array([t["xi"] for t in run.truth])
    assert float(np.abs(t0 - t1).max()) <= b - Q_S / 2


def _emulator(tmp_path: Path, *args: str) -> EmulatorProcess:
    tmp_path.mkdir(parents=True, exist_ok=True)
    (tmp_path / "payload.json").write_text(json.dumps(PAYLOAD.to_document()))
    emulator = EmulatorProcess(tmp_path, "--payload", str(tmp_path / "payload.json"), *args, protocol="modbus")
    realtime_threads(emulator.proc.pid)
    return emulator


def _realtime_run(tmp_path: Path, controller: str):
    emulator = _emulator(tmp_path)
    port = emulator.port
    records = []
    stop = threading.Event()
    try:
        with ModbusTcpDriver.from_config(CFG, "127.0.0.1", port) as drv:
            loop = ControlLoop(CFG, drv, PAYLOAD, record_sink=records.append)

            def run() -> None:
                realtime_threads()
                loop.run_realtime(stop)
            th = threading.Thread(target=run, daemon=True)
            th.start()
            try:
                deadline = time.monotonic() + 10   # idle cycles while the unit synchronises
                while (loop.latest() is None or loop.latest().cycle < 40) and time.monotonic() < deadline:
                    time.sleep(0.01)
                loop.start_run(RunSpec("rt", TRAJ, controller, gain=CFG.control.k_star,
                                       tau=TAU if controller == "computed_force" else None))
                deadline = time.monotonic() + 30
                while loop.state not in ("done", "halted") and time.monotonic() < deadline:
                    time.sleep(0.02)
            finally:
                stop.set()
                th.join(5)
    finally:
        stats = emulator.stop()
    return loop, records, stats


@pytest.mark.slow
def test_experiment1_in_real_time_equals_in_process_within_16_bit_quantisation(tmp_path):
    """The free-running emulator in a process of its own (the unit's own 100 Hz clock, its phase
    set once from the console's first reads), the loop on its own deadlines. A cycle late by
    nearly a period makes one tick apply a command twice (a "slip"), a cycle two periods late is the
    loop's own stall halt, and one later than 50 ms trips the unit's watchdog (a halt, as it must):
    a loaded shared machine can cause either, and such a run is not a like-for-like comparison.
    So each controller gets up to three runs; one must complete slip-free, and it equals the
    in-process run within the bound."""
    for controller in ("constant", "computed_force"):
        ref = run_controller(CFG, TRAJ, PAYLOAD, controller, "ideal",
                             tau=TAU if controller == "computed_force" else None)
        attempts = []
        for attempt in range(3):
            loop, records, stats = _realtime_run(tmp_path / f"{controller}{attempt}", controller)
            assert stats["fault"] is None
            attempts.append((loop.state, loop.halt_reason, stats["slips"], stats["watchdog_trips"]))
            if loop.state == "halted":  # the loop late: its own stall check, or the unit's watchdog
                assert ("control loop stalled" in loop.halt_reason
                        or ("watchdog has tripped" in loop.halt_reason and stats["watchdog_trips"] >= 1)), loop.halt_reason
            if loop.state == "done" and stats["slips"] == 0:
                break
        assert attempts[-1][0] == "done" and attempts[-1][2] == 0, f"{controller}: {attempts}"
        b, dxi, dspread, dlink = compare(ref, records, None)
        assert dxi <= b and dspread <= 2 * b and dlink <= b, (controller, b, dxi, dspread, dlink)
