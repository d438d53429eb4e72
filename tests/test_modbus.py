"""The Modbus TCP driver against the Modbus emulator on loopback (pymodbus on both sides): the
register map and its scaling, refused commands, and each fault halting the loop within one cycle
with its reason and the valves zero; reconnection only while the valves are off; the unit's
watchdog when the console stops."""
from __future__ import annotations

import re
import time

import numpy as np
import pytest
from support.wait import wait_until

from control_core.config import MODBUS_V_PER_COUNT, config_from_dict, load_config
from control_core.hardware.modbus.driver import ModbusTcpDriver, to_register, to_signed
from control_core.hardware.modbus.emulator import ModbusEmulator
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.errors import ConfigError
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset

BASE = load_config()
Q = MODBUS_V_PER_COUNT   # V per count


def make_cfg(**modbus):
    """Short initial test and homing; a timeout of 1 s unless given (a shared machine can pause a
    process for a few hundred ms)."""
    data = BASE.model_dump()
    data["control"].update(initial_test_s=0.1, homing_min_s=0.1)
    data["hardware"]["modbus"].update({"timeout_ms": 1000.0, "reconnect_interval_s": 0.05, **modbus})
    return config_from_dict(data)


CFG = make_cfg()
CFG_FAST = make_cfg(timeout_ms=100.0)   # for the timeout faults


@pytest.fixture
def unit():
    """A lockstep Modbus emulator with the ideal plant (Experiment 1 payload) and a driver on it.
    Its watchdog is 1 s unless told (a test stepping the loop by hand on a shared machine may
    pause longer than 50 ms between two cycles)."""
    made = []

    def make(cfg=CFG, lockstep=True, watchdog_s=1.0, **kw):
        payload = unbalanced_payload(Geometry.from_config(cfg))
        emu = ModbusEmulator(cfg, SimulatorDriver(cfg, plant="ideal", payload=payload), port=0,
                             lockstep=lockstep, watchdog_s=watchdog_s, **kw).start()
        drv = ModbusTcpDriver.from_config(cfg, "127.0.0.1", emu.port)
        made.append((emu, drv))
        return emu, drv, payload

    yield make
    for emu, drv in made:
        drv.close()
        emu.stop()


def running_loop(cfg, drv, payload, cycles_into_run=5):
    loop = ControlLoop(cfg, drv, payload)
    loop.step()
    loop.start_run(RunSpec("mb", preset("experiment1"), "computed_force"))
    for _ in range(400):
        loop.step()
        if loop.state == "running":
            break
    for _ in range(cycles_into_run):
        loop.step()
    assert loop.state == "running", loop.halt_reason
    assert np.any(loop.latest().u != 0)
    return loop


def test_signed_16_bit_registers():
    """closed form: two's complement, −32768..32767 ↔ 0..65535."""
    for raw in (-32768, -32767, -1, 0, 1, 32767):
        assert to_signed([to_register(raw)])[0] == raw
    assert to_register(-1) == 0xFFFF and to_register(-32768) == 0x8000
    assert 32767 * Q == pytest.approx(10.0, abs=1e-12)


def test_sensors_and_valves_cross_the_map_within_one_count(unit):
    """The default map: volts = raw × 10/32767; each value within half a count of the plant's."""
    emu, drv, _ = unit()
    u = np.array([1.0, -2.5, 3.3333, -9.99, 10.0, -10.0])
    f = drv.read()
    assert f.valid and f.fault is None and f.extra["status"] == 0
    drv.write(u)
    assert np.max(np.abs(emu.valves - u)) <= Q / 2 + 1e-12
    f = drv.read()
    lv, gv = emu.driver.plant.sensors()
    assert f.fault is None and np.max(np.abs(f.lvdt_v - lv)) <= Q / 2 + 1e-12
    assert np.max(np.abs(f.gyro_v - gv)) <= Q / 2 + 1e-12
    assert f.extra["valves_enabled"] and f.extra["heartbeat_echo"] == drv.stats()["heartbeat"]
    drv.safe()
    assert np.all(emu.valves == 0) and emu.status == 0


def test_a_relocated_map_with_other_scales_and_offsets(unit):
    """Every address, scale and offset comes from [hardware.modbus]: here a map from 100 on with
    a ±27648-count module (10 V = 27648) and offsets; driver and unit agree within a count."""
    s = 10.0 / 27648
    cfg = make_cfg(lvdt_registers=[105, 104, 103, 102, 101, 100], gyro_registers=[110, 111, 112],
                   status_register=120, heartbeat_echo_register=121, valve_registers=[200, 201, 202, 203, 204, 205],
                   enable_register=210, heartbeat_register=211, unit_id=7,
                   lvdt_scale_v=[s] * 6, lvdt_offset_v=[0.5] * 6, gyro_scale_v=[s] * 3, gyro_offset_v=[0.0, 0.1, -0.1],
                   valve_scale_v=[s] * 6, valve_offset_v=[0.25] * 6)
    emu, drv, _ = unit(cfg)
    assert drv.unit == 7 and emu.url.endswith("?unit=7")
    drv.read()
    u = np.array([9.0, -9.0, 0.0, 1.0, -1.0, 5.0])
    drv.write(u)
    assert np.max(np.abs(emu.valves - u)) <= s / 2 + 1e-12
    f = drv.read()
    lv, gv = emu.driver.plant.sensors()
    assert f.fault is None and np.max(np.abs(f.lvdt_v - lv)) <= s / 2 + 1e-12
    assert np.max(np.abs(f.gyro_v - gv)) <= s / 2 + 1e-12


@pytest.mark.parametrize("change, named", [
    ({"lvdt_registers": [0, 1, 2, 3, 4, 4]}, "input register 4 is used twice"),
    ({"valve_registers": [0, 1, 2, 3, 4]}, "expected 6 register addresses"),
    ({"heartbeat_echo_register": 300}, "span 0..300"),
    ({"enable_register": 5}, "holding register 5 is used twice"),
    ({"gyro_scale_v": [0.0, 1e-4, 1e-4]}, "gyro_scale_v[0] = 0"),
    ({"valve_scale_v": [1e-4] * 6}, "outside the signed 16-bit range"),
    ({"lvdt_range_v": [1.0, -1.0]}, "min must be below max"),
    ({"unit_id": 256}, "unit_id"),
    ({"timeout_ms": 0}, "timeout_ms"),
    ({"lvdt_registers": [0, 1, 2, 3, 4, 70000]}, "0..65535"),
    ({"slave_id": 1}, "slave_id"),
])
def test_a_bad_register_map_is_refused_naming_the_field(change, named):
    data = BASE.model_dump()
    data["hardware"]["modbus"].update(change)
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    assert named in str(info.value)


@pytest.mark.parametrize("u, named", [
    (np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]), "not finite"),
    (np.array([0.0, 0.0, 0.0, 0.0, 0.0, 10.5]), "exceed ±10 V"),
    (np.zeros(5), "shape"),
])
def test_a_bad_command_is_refused_and_the_valves_closed(unit, u, named):
    emu, drv, _ = unit()
    drv.read()
    drv.write(np.full(6, 2.0))
    assert np.all(emu.valves != 0)
    with pytest.raises(ValueError, match=named):
        drv.write(u)
    assert np.all(emu.valves == 0) and emu.status == 0


def test_the_unit_refuses_an_out_of_range_valve_register(unit):
    """A raw valve value beyond ±u_max_v (−32768 = −10.0003 V) is answered with exception 3 and
    changes nothing."""
    from pymodbus.client import ModbusTcpClient

    emu, drv, _ = unit()
    c = ModbusTcpClient("127.0.0.1", port=emu.port, timeout=2.0)
    assert c.connect()
    try:
        ok = c.write_registers(0, [to_register(1000)] * 6 + [1, 1], device_id=1)
        assert not ok.isError() and np.allclose(emu.valves, 1000 * Q)
        bad = c.write_registers(0, [to_register(-32768)] + [0] * 5 + [1, 2], device_id=1)
        assert bad.isError() and bad.exception_code == 3
        assert np.allclose(emu.valves, 1000 * Q) and emu.stats()["writes_refused"] == 1
    finally:
        c.close()


# ---------------------------------------------------------------- faults halt the loop
def connections_closed(emu) -> bool:
    """The emulator has closed every client connection (its server saw each one lost)."""
    server = emu._server
    return server is None or not server.active_connections


def await_drop(emu) -> None:
    """Until a dropped connection has reached the client's socket (the emulator closes it in
    its own thread, after drop_connections() returns)."""
    wait_until(lambda: connections_closed(emu), timeout=5, what="the emulator's connections closed")


FAULTS = {
    "exception": (lambda emu: emu.inject_exception(2), "Modbus exception 2 (illegal data address)"),
    "timeout": (lambda emu: emu.delay_answers(0.5), "no answer within 100 ms"),
    "watchdog": (lambda emu: emu.trip_watchdog(), "watchdog has tripped"),
    "disabled": (lambda emu: emu.disable_valves(), "valves disabled at the I/O unit while driving"),
    "stale": (lambda emu: emu.freeze_heartbeat_echo(), "heartbeat echo stale"),
    "range": (lambda emu: emu.force_input(2, -32768), "LVDT 3 reads -10.0003 V (raw -32768 in input register 2)"),
    "dropped": (lambda emu: emu.drop_connections(), "connection to the I/O unit"),
    "stopped": (lambda emu: emu.stop(), "connection to the I/O unit"),
}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_each_fault_halts_within_one_cycle_with_its_reason(unit, fault):
    cfg = CFG_FAST if fault == "timeout" else CFG
    emu, drv, payload = unit(cfg)
    loop = running_loop(cfg, drv, payload)
    inject, reason = FAULTS[fault]
    inject(emu)
    if fault == "dropped":
        await_drop(emu)   # a dropped connection reaches the client's socket (stop() joins its thread)
    if fault == "stale":
        # The unit still echoes the last heartbeat written before the freeze; the first one it
        # does not echo is written in this cycle, and the next cycle's read finds it stale.
        assert loop.step().state == "running"
    rec = loop.step()
    assert loop.state == "halted" and rec.state == "halted", (fault, loop.halt_reason)
    assert reason in loop.halt_reason and rec.halt_reason == loop.halt_reason
    assert np.all(rec.u == 0)
    emu.delay_answers(0.0)
    if fault == "dropped":
        # No command reaches the unit any more: its watchdog zeroes the valves.
        deadline = time.monotonic() + 2.0
        while np.any(emu.valves != 0) and time.monotonic() < deadline:
            time.sleep(0.005)
        assert emu.watchdog_trips == 1
    elif fault == "timeout":
        # The delayed answers drain; safe() was written meanwhile, and the halted loop keeps it.
        wait_until(lambda: loop.step() is not None and np.all(emu.valves == 0), timeout=5,
                   what="the valves at zero once the delayed answers have drained", detail=lambda: emu.valves)
    assert np.all(emu.valves == 0), (fault, emu.valves)
    assert loop.run_metrics("mb")["status"] == "halted"


def test_a_fault_while_writing_is_reported_by_the_next_read(unit):
    emu, drv, payload = unit(CFG_FAST)
    loop = running_loop(CFG_FAST, drv, payload)
    drv.read()
    emu.delay_answers(0.5)
    drv.write(loop.latest().u)        # times out: no exception, the fault waits for the read
    emu.delay_answers(0.0)
    rec = loop.step()
    assert rec.state == "halted" and "no answer within 100 ms to the write of holding registers 0-7" in loop.halt_reason


def test_a_wrong_unit_id_is_a_modbus_exception(unit):
    """A request to a unit id nobody answers for is a fault that names the unit and the Modbus
    exception the server sent back, whichever code its Modbus library chooses for it (gateway
    target failed, 11, or slave device failure, 4), and no frame is valid."""
    emu, _, payload = unit()
    other = ModbusTcpDriver.from_config(CFG, "127.0.0.1", emu.port, unit=9)
    try:
        f = other.read()
        assert not f.valid and f.fault is not None
        assert "unit=9" in f.fault and re.search(r"Modbus exception \d+", f.fault), f.fault
    finally:
        other.close()


def test_reconnection_only_while_the_valves_are_off(unit):
    """After a dropped connection no request goes out while the console still commands the
    valves; once it has written safe() (halted or idle), the driver reconnects and the console
    can run again after a reset."""
    emu, drv, payload = unit()
    drv.read()
    drv.write(np.full(6, 1.0))
    emu.drop_connections()
    await_drop(emu)
    assert "connection to the I/O unit" in drv.read().fault and not drv.connected
    for _ in range(5):                       # still driving: never reconnects
        drv.write(np.full(6, 1.0))
        time.sleep(0.06)
        f = drv.read()
        assert f.fault is not None and "reconnecting only while the valves are off" in f.fault
    assert drv.stats()["connects"] == 1 and not drv.connected
    drv.safe()                               # the valves commanded off
    f = wait_until(lambda: (f := drv.read()).valid and f.fault is None and drv.connected and f, timeout=5,
                   what="the link back once the valves are off", detail=lambda: drv.stats())
    assert drv.connected and f.valid and f.fault is None and drv.stats()["connects"] == 2
    # Through the loop: a halt latched on the drop, the link back while halted, a new run after reset.
    loop = running_loop(CFG, drv, payload)
    emu.drop_connections()
    await_drop(emu)
    loop.step()
    assert loop.state == "halted" and "connection to the I/O unit" in loop.halt_reason
    deadline = time.monotonic() + 2.0
    while not drv.connected and time.monotonic() < deadline:
        loop.step()
        time.sleep(0.01)
    assert drv.connected and loop.state == "halted"
    loop.step()
    loop.reset()
    loop.step()
    assert loop.state == "idle", loop.halt_reason
    loop.start_run(RunSpec("again", preset("experiment1"), "constant"))
    for _ in range(60):
        loop.step()
    assert loop.state in ("homing", "running"), loop.halt_reason


@pytest.mark.timing
def test_the_units_watchdog_zeroes_the_valves_50_ms_after_the_console_stops(unit):
    """The console stops mid-run (no safe(), no more writes): the unit's watchdog zeroes and
    disables the valves 50 ms after the last heartbeat change, and says so in its status."""
    emu, drv, payload = unit(lockstep=False, watchdog_s=0.05)
    loop = running_loop(CFG, drv, payload)
    assert np.any(emu.valves != 0) and emu.watchdog_trips == 0
    deadline = time.monotonic() + 1.0
    while emu.watchdog_trips == 0 and time.monotonic() < deadline:
        time.sleep(0.002)
    assert emu.watchdog_trips == 1 and np.all(emu.valves == 0)
    assert 0.05 <= emu.last_trip_after_s < 0.1, emu.last_trip_after_s
    rec = loop.step()           # the console comes back: the trip is a fault
    assert rec.state == "halted" and "watchdog has tripped" in loop.halt_reason
    loop.step()                 # halted: safe() (enable = 0) clears the unit's latched trip
    assert emu.status & 1 == 0


def test_lockstep_runs_are_deterministic(unit):
    def run():
        emu, drv, payload = unit()
        loop = running_loop(CFG, drv, payload, cycles_into_run=50)
        return np.array([loop.latest().xi, loop.latest().u])
    assert np.array_equal(run(), run())
