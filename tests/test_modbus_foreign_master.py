"""A second Modbus TCP master on the I/O unit: a foreign client writing the valve and enable
registers at 1 kHz (Modbus has no authentication; the unit applies the last write) moves the
platform while the console is idle, parked or halted. The console notices what it did not
command (control_core/safety/rules.py `Standstill`) within 0.2 s of the first foreign write: a halt
"platform moving while <state> — external command or valve fault", or, already halted, the same
in the halt reason. The console's loop runs in real time against the free-running Modbus
emulator on loopback (control_core/hardware/modbus/emulator.py), as on a bench.

Sources: the register map of ``[hardware.modbus]`` (docs/PROTOCOL.md, Modbus); the thresholds
``safety.standstill_*`` of config/platform.toml."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from control_core.config import MODBUS_V_PER_COUNT, config_from_dict, load_config
from control_core.hardware.modbus.driver import ModbusTcpDriver, to_register
from control_core.hardware.modbus.emulator import ModbusEmulator
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.runtime.loop import ControlLoop
from control_core.model.statics import Payload

BASE = load_config()
#: The foreign command, V on every valve: a few cm/s on every link (the attack seen: +25 cm in 3 s).
FOREIGN_V = 1.0
WITHIN_S = 0.2


def make_cfg():
    """A Modbus timeout of 1 s and the stall limit of tests not about stalls (a shared machine
    pauses processes now and then)."""
    from support.console import TEST_STALL_S
    data = BASE.model_dump()
    data["hardware"]["modbus"].update({"timeout_ms": 1000.0})
    data["safety"].update({"stall_s": TEST_STALL_S})
    return config_from_dict(data)


CFG = make_cfg()


class Bench:
    """The emulated unit (free-running, ideal plant) and a console loop in real time on it."""

    def __init__(self):
        self.emu = ModbusEmulator(CFG, SimulatorDriver(CFG, plant="ideal", payload=Payload()), port=0,
                                  lockstep=False, watchdog_s=1.0).start()
        self.drv = ModbusTcpDriver.from_config(CFG, "127.0.0.1", self.emu.port)
        self.loop = ControlLoop(CFG, self.drv, Payload())
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.loop.run_realtime, args=(self.stop,), daemon=True)
        self.thread.start()

    def wait(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < deadline, f"{what}: {self.loop.state} ({self.loop.halt_reason})"
            time.sleep(0.005)

    def settle(self) -> None:
        """Let the standstill rule take its reference (its settle time and a margin)."""
        c0 = self.loop.latest().cycle if self.loop.latest() else 0
        need = int((CFG.safety.standstill_settle_s + 0.3) * CFG.control.rate_hz)
        self.wait(lambda: self.loop.latest() is not None and self.loop.latest().cycle >= c0 + need, 10, "settle")

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.drv.close()
        self.emu.stop()


class ForeignMaster:
    """A second Modbus TCP client writing valves (+FOREIGN_V on each) and enable = 1 at ~1 kHz."""

    def __init__(self, port: int):
        from pymodbus.client import ModbusTcpClient
        self.client = ModbusTcpClient("127.0.0.1", port=port, timeout=2.0)
        assert self.client.connect()
        raw = to_register(int(round(FOREIGN_V / MODBUS_V_PER_COUNT)))
        self.block = [raw] * 6 + [1]          # valve registers 0-5 and the enable register 6
        self.first_write: float | None = None
        self.writes = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self.stop.is_set():
            answer = self.client.write_registers(0, self.block, device_id=CFG.hardware.modbus.unit_id)
            if self.first_write is None and not answer.isError():
                self.first_write = time.monotonic()
            self.writes += 1
            next_t += 0.001
            time.sleep(max(0.0, next_t - time.monotonic()))

    def __enter__(self) -> "ForeignMaster":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5)
        self.client.close()


@pytest.fixture
def bench():
    b = Bench()
    try:
        b.wait(lambda: b.loop.latest() is not None, 20, "first cycle")
        yield b
    finally:
        b.close()


def seen_within(bench: Bench, master: ForeignMaster, text: str) -> float:
    """Seconds from the foreign master's first write until the loop's halt reason has `text`."""
    bench.wait(lambda: text in (bench.loop.halt_reason or ""), 5.0, f"no '{text}'")
    t_seen = time.monotonic()
    assert master.first_write is not None
    return t_seen - master.first_write


def moved_cm(bench: Bench, before: np.ndarray) -> float:
    return float(np.max(np.abs(bench.emu.driver.truth()["xi"] - before)))


@pytest.mark.parametrize("state", ["idle", "parked"])
def test_a_foreign_master_moving_the_platform_halts_within_0_2_s(bench, state):
    loop = bench.loop
    if state == "parked":
        loop.park()
        bench.wait(lambda: loop.state == "parked", 30, "parked")
    bench.settle()
    assert loop.state == state, loop.halt_reason
    before = bench.emu.driver.truth()["xi"].copy()
    with ForeignMaster(bench.emu.port) as master:
        latency = seen_within(bench, master, f"platform moving while {state} — external command or valve fault")
    assert loop.state == "halted"
    assert moved_cm(bench, before) > CFG.safety.standstill_tolerance_cm   # the attack was real
    print(f"\nforeign master while {state}: alarm {latency * 1e3:.0f} ms after its first write "
          f"({master.writes} writes)")
    assert latency <= WITHIN_S, latency


def test_a_foreign_master_while_halted_is_named_in_the_halt_reason(bench):
    loop = bench.loop
    loop.halt("operator halt")
    bench.wait(lambda: loop.latest() is not None and loop.latest().state == "halted", 5, "halted")
    bench.settle()
    before = bench.emu.driver.truth()["xi"].copy()
    with ForeignMaster(bench.emu.port) as master:
        latency = seen_within(bench, master, "platform moving while halted — external command or valve fault")
        bench.wait(lambda: any("platform moving while halted" in w for w in loop.status().warnings), 2,
                   "no warning")
    assert loop.state == "halted" and loop.halt_reason.startswith("operator halt; then platform moving")
    assert moved_cm(bench, before) > CFG.safety.standstill_tolerance_cm
    print(f"\nforeign master while halted: alarm {latency * 1e3:.0f} ms after its first write")
    assert latency <= WITHIN_S, latency
