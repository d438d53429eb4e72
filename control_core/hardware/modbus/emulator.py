"""A stand-in for a Modbus TCP analog I/O unit: pymodbus' Modbus TCP server with a simulated
platform behind it, on the register map of ``[hardware.modbus]`` (docs/PROTOCOL.md, Modbus).

``ModbusEmulator(cfg, driver)`` wraps an in-process :class:`~control_core.hardware.interface.Driver`
whose ``read()`` advances the platform by one period and samples it (the SimulatorDriver) and
behaves as the unit's program does:

- the input registers hold the latest sample (signed 16-bit, raw = round((V − offset)/scale),
  saturated at the 16-bit range as an ADC saturates), the status bits and the heartbeat echo;
- a write of the holding registers applies the valves (enable = 1) or zeroes and disables them
  (enable = 0); a valve value beyond ±u_max_v or an enable other than 0/1 is refused with
  exception 3 (illegal data value) and changes nothing;
- watchdog: when the heartbeat register has not changed for ``watchdog_s`` (50 ms) while the
  valves are enabled, they are zeroed and disabled and status bit 0 set; the trip stays latched
  until a write with enable = 0;
- free-running (default): the platform advances one period every 1/rate_hz s on absolute
  deadlines with the valves applied then. Its phase is set once, as a unit whose sampling is
  synchronised to its fieldbus cycle: after the first ``SYNC_READS`` reads of the console it
  samples a quarter of a period (``SYNC_MARGIN``) before the earliest of them (a console's
  cycles can start late, never early), then runs free. Each console cycle then reads the sample of one tick and its command is
  applied at the next, as in-process. Once synchronised, a tick that applies no new command or a
  command that no tick applied is counted in ``stats()["slips"]``;
- lockstep (``lockstep=True``): the platform advances one period per write of the heartbeat
  register, so a run is deterministic.

Faults can be injected for tests (an exception answer, a delayed answer, a frozen heartbeat echo,
a tripped watchdog, valves disabled at the unit, an input register forced to a raw value, the
connections dropped). Everything runs in one thread with its own asyncio event loop.
"""
from __future__ import annotations

import asyncio
import logging
import math
import threading
import time

import numpy as np

from ..interface import Driver
from .driver import STATUS_VALVES_ENABLED, STATUS_WATCHDOG_TRIPPED, to_register, to_signed
from ..sim.unit_platform import StandIn, TickSchedule, UnitPlatform

log = logging.getLogger(__name__)

__all__ = ["ModbusEmulator", "DEFAULT_PORT"]

#: Modbus TCP's own port is 502 (privileged); the emulator's default is the usual unprivileged one.
DEFAULT_PORT = 5020
_FC_READ_INPUT, _FC_READ_HOLDING, _FC_WRITE_SINGLE, _FC_WRITE_MULTIPLE = 4, 3, 6, 16
#: Free-running: console reads observed before the sampling phase is set, and how long before the
#: earliest of them (modulo a period), as a fraction of the period, the unit samples: a tick may
#: then fire that much late, and a console cycle (its read and write) nearly three quarters of a
#: period late, before a command misses its tick.
SYNC_READS = 25
SYNC_MARGIN = 0.25


class ModbusEmulator(StandIn):
    """The I/O unit: a Modbus TCP server on the configured register map with ``driver`` behind it.

    Parameters
    ----------
    cfg : Config; ``cfg.hardware.modbus`` is the register map and scaling, ``cfg.actuator.u_max_v``
        the valve range (V), ``cfg.control.rate_hz`` the default sampling rate.
    driver : in-process Driver; ``read()`` must advance the platform by 1/rate_hz s.
    host, port : where to listen (port 0: an ephemeral port, see :attr:`port`).
    unit : the unit id it answers (default ``cfg.hardware.modbus.unit_id``); a request to another
        unit gets a Modbus exception answer (its code is the Modbus library's choice).
    rate_hz : Hz, free-running sampling rate (default cfg.control.rate_hz).
    lockstep : advance one period per heartbeat write instead of in real time.
    watchdog_s : s, valves zeroed when the heartbeat does not change for this long
        (default ``cfg.hardware.modbus.watchdog_ms``).
    """

    def __init__(self, cfg, driver: Driver, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 unit: int | None = None, rate_hz: float | None = None, lockstep: bool = False,
                 watchdog_s: float | None = None):
        m = cfg.hardware.modbus
        rate = cfg.control.rate_hz if rate_hz is None else float(rate_hz)
        if not (math.isfinite(rate) and 0 < rate <= 5000):
            raise ValueError(f"rate_hz = {rate_hz!r} Hz must be in (0, 5000]")
        wd = m.watchdog_ms / 1000.0 if watchdog_s is None else float(watchdog_s)
        if not (math.isfinite(wd) and wd > 0):
            raise ValueError(f"watchdog_s = {watchdog_s!r} s must be a finite number > 0")
        self.platform = UnitPlatform(driver, wd, record_truth=True)
        self.platform.sample = (np.zeros(6), np.zeros(3))
        self.unit = m.unit_id if unit is None else int(unit)
        if not 0 <= self.unit <= 255:
            raise ValueError(f"unit = {unit!r} must be a Modbus unit id in 0..255")
        self.cfg, self.map, self.driver = cfg, m, driver
        self.host = host
        self.rate_hz, self.period = rate, 1.0 / rate
        self.lockstep = bool(lockstep)
        self.watchdog_s = wd
        self.u_max_v = float(cfg.actuator.u_max_v)
        self._requested_port = int(port)

        inputs = (*m.lvdt_registers, *m.gyro_registers, m.status_register, m.heartbeat_echo_register)
        self._in_lo, self._in_n = min(inputs), max(inputs) - min(inputs) + 1
        holding = (*m.valve_registers, m.enable_register, m.heartbeat_register)
        self._out_lo, self._out_n = min(holding), max(holding) - min(holding) + 1
        self._hold = [0] * self._out_n
        self._inputs = [0] * self._in_n

        self._loop: asyncio.AbstractEventLoop | None = None
        self._server = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._port: int | None = None

        self._wd_handle = None
        self._echo = 0
        self._read_truth: dict | None = None
        self._ticker = None
        self._changes_since_tick = 0
        self._read_times: list[float] | None = []   # None once the phase is set
        # fault injection
        self._exception_next: list[int] = []
        self._delay_s = 0.0
        self._echo_frozen = False
        self._locally_disabled = False
        self._forced: dict[int, int] = {}
        self._counters = {"reads": 0, "writes": 0, "writes_refused": 0, "heartbeat_changes": 0,
                          "watchdog_trips": 0, "steps": 0, "overruns": 0, "exceptions_injected": 0,
                          "slips": 0}

    # ------------------------------------------------------------------ life cycle
    def start(self) -> "ModbusEmulator":
        """Bind and start serving in a thread of its own; returns self."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self.driver.write(np.zeros(6))
        self._advance()   # the first sample, as the controller's first read() of the simulator
        self._thread = threading.Thread(target=self._thread_main, name="modbus-io-unit-emulator", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._start_error is not None:
            raise self._start_error
        if self._port is None:
            raise RuntimeError("the Modbus emulator did not start within 10 s")
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Close every connection and the listener, stop the thread, zero the valves."""
        loop = self._loop
        if loop is not None and self._thread is not None and self._thread.is_alive():
            fut = asyncio.run_coroutine_threadsafe(self._shutdown(), loop)
            try:
                fut.result(timeout)
            except Exception:   # the thread may already be gone
                log.debug("emulator shutdown", exc_info=True)
            self._thread.join(timeout)
        self.platform.make_safe()

    @property
    def port(self) -> int:
        if self._port is None:
            raise RuntimeError("emulator not started")
        return self._port

    @property
    def url(self) -> str:
        """The console's driver URL for this unit."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"modbus-tcp://{host}:{self.port}?unit={self.unit}"

    @property
    def status(self) -> int:
        return ((STATUS_WATCHDOG_TRIPPED if self.platform.tripped else 0)
                | (STATUS_VALVES_ENABLED if self.platform.enabled else 0))

    def truth_at_read(self) -> dict | None:
        """The platform's true state (the plant driver's ``truth()``) when the sample that the last
        read of the input registers returned was taken; None before any read."""
        return self._read_truth

    @property
    def watchdog_trips(self) -> int:
        return self._counters["watchdog_trips"]

    def stats(self) -> dict:
        out = dict(self._counters)
        out.update(status=self.status, valves_v=self.valves.tolist(), fault=self.fault,
                   last_trip_after_s=self.last_trip_after_s, heartbeat_echo=self._echo)
        return out

    # ------------------------------------------------------------------ fault injection
    def _call(self, fn, *args) -> None:
        """Run fn in the emulator's thread (no race with a request being answered)."""
        if self._loop is None or self._loop.is_closed():
            fn(*args)
            return
        done = threading.Event()

        def run():
            try:
                fn(*args)
            finally:
                done.set()
        self._loop.call_soon_threadsafe(run)
        done.wait(5.0)

    def inject_exception(self, code: int, count: int = 1) -> None:
        """The next `count` reads of the input registers are answered with exception `code`
        (a Modbus exception code: 1-8, 10, 11)."""
        from pymodbus.constants import ExcCodes

        ExcCodes(int(code))   # ValueError for a code Modbus does not define
        self._call(lambda: self._exception_next.extend([int(code)] * count))

    def delay_answers(self, seconds: float) -> None:
        """Every answer from now on waits `seconds` first (0: none)."""
        self._call(setattr, self, "_delay_s", float(seconds))

    def freeze_heartbeat_echo(self, frozen: bool = True) -> None:
        """The heartbeat echo stops following the heartbeat register (the watchdog still runs)."""
        self._call(setattr, self, "_echo_frozen", bool(frozen))

    def trip_watchdog(self) -> None:
        """Trip the watchdog now, as if the heartbeat had stopped."""
        self._call(self._trip)

    def disable_valves(self, disabled: bool = True) -> None:
        """Valves disabled at the unit (a local stop): outputs zero, status bit 1 clear."""
        def apply():
            self._locally_disabled = bool(disabled)
            if disabled:
                self.platform.zero_valves()
            self._publish()
        self._call(apply)

    def force_input(self, address: int, raw: int | None) -> None:
        """Input register `address` reads `raw` (signed 16-bit) from now on; None: the sample again."""
        def apply():
            if raw is None:
                self._forced.pop(int(address), None)
            else:
                self._forced[int(address)] = int(raw)
            self._publish()
        self._call(apply)

    def drop_connections(self) -> None:
        """Close every client connection (the listener stays): the peer sees the connection drop."""
        def apply():
            if self._server is not None:
                for conn in list(self._server.active_connections.values()):
                    conn.close()
        self._call(apply)

    # ------------------------------------------------------------------ the unit
    def _thread_main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:   # report a failure to start; never leave the valves driven
            if not self._ready.is_set():
                self._start_error = exc
                self._ready.set()
            else:
                log.exception("Modbus emulator thread failed")
                self.platform.fault = f"emulator thread failed: {type(exc).__name__}: {exc}"
            try:
                self.platform.make_safe()
            except Exception:
                log.exception("driver.safe() failed")
        finally:
            loop.close()

    async def _serve(self) -> None:
        from pymodbus.server import ModbusTcpServer
        from pymodbus.simulator import DataType, SimData, SimDevice

        bits = [SimData(0, values=[False] * 16, datatype=DataType.BITS)]
        device = SimDevice(self.unit, simdata=(
            bits, [SimData(0, values=[False] * 16, datatype=DataType.BITS)],
            [SimData(self._out_lo, count=self._out_n, values=0, datatype=DataType.REGISTERS)],
            [SimData(self._in_lo, count=self._in_n, values=0, datatype=DataType.REGISTERS)]),
            action=self._action)
        self._server = ModbusTcpServer(device, address=(self.host, self._requested_port))
        await self._server.serve_forever(background=True)
        self._port = self._server.transport.sockets[0].getsockname()[1]
        self._publish()
        self._stopping = asyncio.Event()
        self._ready.set()
        if not self.lockstep:
            self._ticker = asyncio.ensure_future(self._tick(asyncio.get_running_loop().time() + self.period))
        await self._stopping.wait()
        if self._ticker is not None:
            self._ticker.cancel()
        await self._server.shutdown()

    async def _shutdown(self) -> None:
        if self._wd_handle is not None:
            self._wd_handle.cancel()
        self._stopping.set()

    async def _action(self, fc, start_address, address, count, registers, set_values):
        """pymodbus' hook, called before every answer; returns an exception code or None."""
        from pymodbus.constants import ExcCodes

        if self._delay_s > 0:
            await asyncio.sleep(self._delay_s)
        if fc == _FC_READ_INPUT:
            self._counters["reads"] += 1
            if self._exception_next:
                self._counters["exceptions_injected"] += 1
                return ExcCodes(self._exception_next.pop(0))
            if self.fault is not None:
                return ExcCodes.DEVICE_FAILURE
            registers[:self._in_n] = self._inputs
            self._read_truth = self.platform.sample_truth
            if self._read_times is not None and not self.lockstep:
                self._sync(self._loop.time())
            return None
        if fc in (_FC_WRITE_SINGLE, _FC_WRITE_MULTIPLE) and set_values is not None:
            return self._write(address - start_address, list(set_values), registers)
        return None

    def _write(self, offset: int, values: list, registers: list):
        from pymodbus.constants import ExcCodes

        hold = list(registers[:self._out_n])
        hold[offset:offset + len(values)] = values
        m = self.map
        raw = to_signed([hold[a - self._out_lo] for a in m.valve_registers])
        u = raw * np.array(m.valve_scale_v) + np.array(m.valve_offset_v)
        enable = hold[m.enable_register - self._out_lo]
        if np.any(np.abs(u) > self.u_max_v) or enable not in (0, 1):
            self._counters["writes_refused"] += 1
            return ExcCodes.ILLEGAL_VALUE
        self._counters["writes"] += 1
        hb_addr = m.heartbeat_register - self._out_lo
        hb = hold[hb_addr]
        touched = offset <= hb_addr < offset + len(values)
        if touched and hb != self._hold[hb_addr]:
            self._heartbeat_changed()
        self._hold = hold
        if touched and not self._echo_frozen:
            self._echo = hb
        pf = self.platform
        if enable == 0:
            pf.clear_trip()
            pf.zero_valves()
        elif not pf.tripped and not self._locally_disabled and pf.fault is None:
            pf.set_valves(u, True)
        if self.lockstep and touched and self.fault is None:
            self._step()
        else:
            self._publish()
        return None

    def _heartbeat_changed(self) -> None:
        self._counters["heartbeat_changes"] += 1
        self._changes_since_tick += 1
        self.platform.feed(time.monotonic())
        if self._wd_handle is not None:
            self._wd_handle.cancel()
        self._wd_handle = self._loop.call_later(self.watchdog_s, self._watchdog)

    def _sync(self, now: float) -> None:
        """Collect the console's read times; after SYNC_READS of them, move the sampling phase to
        SYNC_MARGIN periods before the earliest (offsets taken modulo a period around the first)."""
        times = self._read_times
        times.append(now)
        if len(times) < SYNC_READS:
            return
        p = self.period
        offsets = [((t - times[0] + 0.5 * p) % p) - 0.5 * p for t in times]
        phase = times[0] + min(offsets) - SYNC_MARGIN * p
        first = phase + math.ceil((now - phase) / p + 1e-9) * p
        self._read_times = None
        if self._ticker is not None:
            self._ticker.cancel()
        self._changes_since_tick = 0
        self._ticker = asyncio.ensure_future(self._tick(first))
        log.info("sampling synchronised to the console's cycle")

    def _watchdog(self) -> None:
        self._wd_handle = None
        pf = self.platform
        if pf.armed and not pf.tripped and pf.enabled:
            self._trip(time.monotonic())
            log.warning("watchdog: heartbeat unchanged for %.1f ms, valves zeroed", pf.last_trip_after_s * 1e3)

    def _trip(self, now: float | None = None) -> None:
        self.platform.trip(now)
        self._counters["watchdog_trips"] += 1
        self._publish()

    def _advance(self) -> None:
        self.platform.advance()
        self._counters["steps"] += 1

    def _step(self) -> None:
        if self.platform.step():   # a platform that refuses (a pose outside its range) is a fault
            self._counters["steps"] += 1
        self._publish()

    def _encode(self, volts: np.ndarray, scale, offset) -> np.ndarray:
        raw = np.rint((volts - np.asarray(offset)) / np.asarray(scale))
        return np.clip(np.nan_to_num(raw, nan=-32768.0), -32768, 32767).astype(np.int64)

    def _publish(self) -> None:
        """The input registers from the latest sample, the status and the echo."""
        m = self.map
        lv, gv = self.platform.sample
        regs = [0] * self._in_n
        for a, r in zip(m.lvdt_registers, self._encode(lv, m.lvdt_scale_v, m.lvdt_offset_v)):
            regs[a - self._in_lo] = to_register(r)
        for a, r in zip(m.gyro_registers, self._encode(gv, m.gyro_scale_v, m.gyro_offset_v)):
            regs[a - self._in_lo] = to_register(r)
        regs[m.status_register - self._in_lo] = self.status
        regs[m.heartbeat_echo_register - self._in_lo] = self._echo
        for a, r in self._forced.items():
            if 0 <= a - self._in_lo < self._in_n:
                regs[a - self._in_lo] = to_register(r)
        self._inputs = regs

    async def _tick(self, first: float) -> None:
        loop = asyncio.get_running_loop()
        ticks = TickSchedule(self.period, first)
        while True:
            await asyncio.sleep(max(0.0, ticks.next_tick - loop.time()))
            self._counters["overruns"] += ticks.catch_up(loop.time())
            if self._read_times is None:
                n, self._changes_since_tick = self._changes_since_tick, 0
                self._counters["slips"] += 1 if n == 0 else n - 1
            if self.platform.fault is None:
                self._step()
            ticks.advance()
