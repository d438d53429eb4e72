"""The Modbus TCP driver: a commodity analog I/O unit (bus coupler with ±10 V terminals, remote
I/O) as the platform's I/O, through pymodbus' synchronous client (register map in
``docs/PROTOCOL.md``, Modbus, and ``config/platform.toml`` ``[hardware.modbus]``).

Each control cycle is two Modbus transactions: ``read()`` reads the input registers (LVDTs,
gyros, status, heartbeat echo) in one request (function 4), ``write(u)`` writes the holding
registers (valves, enable, heartbeat + 1) in one request (function 16); ``safe()`` writes zero
valves with enable = 0. The enable is 1 only while a valve is driven (some u_i ≠ 0): a console
that commands zero (idle, initial test, done) keeps the unit's valves disabled, so a pause of
its cycle then trips nothing that matters, while the same pause during a run is a fault. The synchronous client is used because it is the shorter path: one
``send`` and one ``select``/``recv`` in the calling thread, no event loop to hand the request to
and back.

Faults the driver detects are reported through :attr:`SensorFrame.fault` (the loop halts at once
with that reason); a fault found while writing is reported by the next ``read()``, so ``write``
raises only for a bad command (which it replaces by ``safe()``):

- no answer within ``timeout_ms``; a Modbus exception response; a malformed answer;
- the unit's watchdog bit set, or its valves disabled, after it received a command with enable = 1;
- the heartbeat echo stale: not one of the last ``heartbeat_max_lag + 1`` heartbeats written;
- an input value outside its configured range (e.g. raw −32768, a wire break on many modules);
- the connection dropped. The driver then reconnects only while the valves are commanded off
  (after a ``safe()``, with nothing but zero commands since), at most every
  ``reconnect_interval_s``: a halted or idle console, never in the middle of a run.
"""
from __future__ import annotations

import logging
import math
import socket
import threading
import time
from collections import deque

import numpy as np

from ...config import Config, ModbusConfig
from ..interface import Driver, SensorFrame

log = logging.getLogger(__name__)
# pymodbus logs each timeout, skipped answer and lost connection itself, with hex dumps; the driver
# reports every one of them as a fault with its reason, so only pymodbus' critical messages pass.
logging.getLogger("pymodbus").setLevel(logging.CRITICAL)

__all__ = ["ModbusTcpDriver", "build_from_url", "EXCEPTION_NAMES", "STATUS_WATCHDOG_TRIPPED", "STATUS_VALVES_ENABLED",
           "to_signed", "to_register"]

#: Status register bits.
STATUS_WATCHDOG_TRIPPED = 0x0001
STATUS_VALVES_ENABLED = 0x0002

#: Modbus exception codes (Modbus Application Protocol v1.1b3, section 7).
EXCEPTION_NAMES = {1: "illegal function", 2: "illegal data address", 3: "illegal data value",
                   4: "server device failure", 5: "acknowledge", 6: "server device busy",
                   7: "negative acknowledge", 8: "memory parity error", 10: "gateway path unavailable",
                   11: "gateway target device failed to respond"}

_NAN6 = np.full(6, np.nan)
_NAN3 = np.full(3, np.nan)


def to_signed(regs) -> np.ndarray:
    """Register values 0..65535 as signed 16-bit integers (two's complement), int array."""
    raw = np.asarray(regs, dtype=np.int64)
    return np.where(raw >= 32768, raw - 65536, raw)


def to_register(raw: int) -> int:
    """A signed 16-bit value −32768..32767 as the unsigned register value 0..65535."""
    return int(raw) & 0xFFFF


class ModbusTcpDriver(Driver):
    """The controller's side of a Modbus TCP I/O unit.

    Parameters
    ----------
    host, port : the unit's address (Modbus TCP's port is 502).
    unit : the Modbus unit id (default: ``mapping.unit_id``).
    mapping : the register map, scales, timeout and watchdog settings (``[hardware.modbus]``).
    u_max_v : V, a valve command beyond ±u_max_v is refused by ``write``.
    connect : connect now (else at the first ``read()``).
    """

    mode = "hardware"
    paces_cycle = False

    def __init__(self, host: str, port: int = 502, *, unit: int | None = None,
                 mapping: ModbusConfig | None = None, u_max_v: float = 10.0, connect: bool = True):
        from pymodbus.client import ModbusTcpClient

        m = mapping if mapping is not None else ModbusConfig()
        unit = m.unit_id if unit is None else int(unit)
        if not 0 <= unit <= 255:
            raise ValueError(f"Modbus unit id {unit} must be in 0..255")
        if not (math.isfinite(u_max_v) and u_max_v > 0):
            raise ValueError(f"u_max_v = {u_max_v!r} V must be a finite number > 0")
        self.host, self.port, self.unit, self.map = host, int(port), unit, m
        shown = f"[{host}]" if ":" in host else host
        self.url = f"modbus-tcp://{shown}:{self.port}?unit={unit}"
        self.timeout = m.timeout_ms / 1000.0
        self.u_max_v = float(u_max_v)

        inputs = (*m.lvdt_registers, *m.gyro_registers, m.status_register, m.heartbeat_echo_register)
        self._in_lo = min(inputs)
        self._in_n = max(inputs) - self._in_lo + 1
        self._lvdt_i = np.array(m.lvdt_registers) - self._in_lo
        self._gyro_i = np.array(m.gyro_registers) - self._in_lo
        self._status_i = m.status_register - self._in_lo
        self._echo_i = m.heartbeat_echo_register - self._in_lo
        holding = (*m.valve_registers, m.enable_register, m.heartbeat_register)
        self._out_lo = min(holding)
        self._out_n = max(holding) - self._out_lo + 1
        self._valve_i = [a - self._out_lo for a in m.valve_registers]
        self._enable_i = m.enable_register - self._out_lo
        self._hb_i = m.heartbeat_register - self._out_lo
        self._lvdt_scale, self._lvdt_offset = np.array(m.lvdt_scale_v), np.array(m.lvdt_offset_v)
        self._gyro_scale, self._gyro_offset = np.array(m.gyro_scale_v), np.array(m.gyro_offset_v)
        self._valve_scale, self._valve_offset = np.array(m.valve_scale_v), np.array(m.valve_offset_v)
        for i, (s, o) in enumerate(zip(m.valve_scale_v, m.valve_offset_v)):
            for v in (-self.u_max_v, self.u_max_v):
                if not -32768 <= round((v - o) / s) <= 32767:
                    raise ValueError(f"valve {i + 1}: {v:+g} V does not fit a signed 16-bit register with "
                                     f"scale {s:g} V per count and offset {o:g} V")
        self._in_desc = f"input registers {self._in_lo}-{self._in_lo + self._in_n - 1}"
        self._out_desc = f"holding registers {self._out_lo}-{self._out_lo + self._out_n - 1}"

        self._client = ModbusTcpClient(host, port=self.port, timeout=self.timeout, retries=0)
        self._lock = threading.RLock()      # one transaction at a time (halt() may come from any thread)
        self._connected = False
        self._lost: str | None = "not connected yet"   # why there is no connection
        self._off = True                    # valves commanded off since the connection was lost
        self._last_attempt = -math.inf
        self._pending_fault: str | None = None   # found while writing; reported by the next read
        self._heartbeat = 0
        self._history: deque = deque(maxlen=m.heartbeat_max_lag + 1)   # (heartbeat, enable) written
        self._seq = 0
        self._closed = False
        self._last_rtt = math.nan
        self._stats = {"reads": 0, "writes": 0, "safe_writes": 0, "timeouts": 0, "exceptions": 0,
                       "faults": 0, "connects": 0, "connect_failures": 0, "connections_lost": 0,
                       "refused_commands": 0}
        if connect:
            with self._lock:
                self._try_connect()

    @classmethod
    def from_config(cls, cfg: Config, host: str, port: int = 502, unit: int | None = None,
                    **kw) -> "ModbusTcpDriver":
        """The driver for a configured platform: ``cfg.hardware.modbus``, range ±cfg.actuator.u_max_v."""
        return cls(host, port, unit=unit, mapping=cfg.hardware.modbus, u_max_v=cfg.actuator.u_max_v, **kw)

    # ------------------------------------------------------------------ connection
    def _try_connect(self) -> bool:
        self._last_attempt = time.monotonic()
        if self._client.connect():
            # One small request per transaction: never hold it back to coalesce (Nagle).
            self._client.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._connected, self._lost = True, None
            self._history.clear()
            self._stats["connects"] += 1
            log.info("connected to the Modbus I/O unit %s", self.url)
            return True
        self._stats["connect_failures"] += 1
        self._lost = f"cannot connect to the I/O unit at {self.url}"
        return False

    def _drop(self, why: str) -> None:
        """The connection is gone: close the socket; no request goes out until a reconnection."""
        if self._connected:
            self._stats["connections_lost"] += 1
            log.error("Modbus I/O unit %s: %s", self.url, why)
        self._connected = False
        self._lost = why
        self._off = False
        self._client.close()

    def _transaction(self, what: str, call):
        """Run one request; returns (response, fault text or None)."""
        from pymodbus.exceptions import ConnectionException, ModbusIOException

        if not self._client.connected:   # pymodbus closed the socket by itself (peer closed)
            self._drop(f"connection to the I/O unit at {self.url} lost")
            return None, self._lost
        t0 = time.perf_counter()
        try:
            rsp = call()
        except ConnectionException as exc:
            how = "closed by the unit" if "unexpectedly closed" in str(exc) else "refused or reset"
            self._drop(f"connection to the I/O unit at {self.url} lost during the {what} ({how})")
            return None, self._lost
        except ModbusIOException as exc:
            if not self._client.connected:
                self._drop(f"connection to the I/O unit at {self.url} lost during the {what}")
                return None, self._lost
            if "No response" in str(exc):
                self._stats["timeouts"] += 1
                return None, (f"I/O unit at {self.url}: no answer within {self.map.timeout_ms:g} ms "
                              f"to the {what}")
            return None, f"I/O unit at {self.url}: bad answer to the {what}: {exc}"
        except OSError as exc:
            self._drop(f"connection to the I/O unit at {self.url} lost during the {what} ({exc})")
            return None, self._lost
        self._last_rtt = time.perf_counter() - t0
        if rsp.isError():
            self._stats["exceptions"] += 1
            code = getattr(rsp, "exception_code", None)
            name = EXCEPTION_NAMES.get(code, "unknown")
            return None, f"I/O unit at {self.url}: Modbus exception {code} ({name}) to the {what}"
        return rsp, None

    # ------------------------------------------------------------------ reading
    def _no_frame(self, fault: str) -> SensorFrame:
        self._stats["faults"] += 1
        return SensorFrame(seq=self._seq, timestamp=math.nan, lvdt_v=_NAN6.copy(), gyro_v=_NAN3.copy(),
                           valid=False, fault=fault)

    def read(self) -> SensorFrame:
        """Read the input registers once → SensorFrame (volts); a fault in ``frame.fault``."""
        if self._closed:
            raise RuntimeError("ModbusTcpDriver is closed")
        with self._lock:
            if self._pending_fault is not None:
                fault, self._pending_fault = self._pending_fault, None
                return self._no_frame(fault)
            if not self._connected:
                # Reconnect only while the valves are commanded off (halted or idle console).
                due = time.monotonic() - self._last_attempt >= self.map.reconnect_interval_s
                if not (self._off and due and self._try_connect()):
                    return self._no_frame(f"{self._lost}; reconnecting only while the valves are off")
            rsp, fault = self._transaction(
                f"read of {self._in_desc}",
                lambda: self._client.read_input_registers(self._in_lo, count=self._in_n, device_id=self.unit))
            if fault is not None:
                return self._no_frame(fault)
            regs = getattr(rsp, "registers", None)
            if regs is None or len(regs) != self._in_n:
                n = None if regs is None else len(regs)
                return self._no_frame(f"I/O unit at {self.url}: {n} registers in the answer to the read "
                                      f"of {self._in_desc} (asked {self._in_n})")
            self._stats["reads"] += 1
            return self._decode(regs)

    def _decode(self, regs) -> SensorFrame:
        raw = to_signed(regs)
        lv = raw[self._lvdt_i] * self._lvdt_scale + self._lvdt_offset
        gv = raw[self._gyro_i] * self._gyro_scale + self._gyro_offset
        status = int(regs[self._status_i])
        echo = int(regs[self._echo_i])
        self._seq += 1
        fault = (self._range_fault(lv, raw, self._lvdt_i, self.map.lvdt_range_v, "LVDT", "123456")
                 or self._range_fault(gv, raw, self._gyro_i, self.map.gyro_range_v, "gyro", "PQR")
                 or self._unit_fault(status, echo))
        if fault is not None:
            self._stats["faults"] += 1
        return SensorFrame(seq=self._seq, timestamp=time.monotonic(), lvdt_v=lv, gyro_v=gv, fault=fault,
                           extra={"status": status, "heartbeat_echo": echo, "rtt_s": self._last_rtt,
                                  "watchdog_tripped": bool(status & STATUS_WATCHDOG_TRIPPED),
                                  "valves_enabled": bool(status & STATUS_VALVES_ENABLED)})

    def _range_fault(self, volts, raw, idx, rng, name: str, labels: str) -> str | None:
        lo, hi = rng
        bad = (volts < lo) | (volts > hi)
        if not bad.any():
            return None
        i = int(np.argmax(bad))
        return (f"{name} {labels[i]} reads {volts[i]:.4f} V (raw {int(raw[idx[i]])} in input register "
                f"{self._in_lo + int(idx[i])}), outside its range [{lo:g}, {hi:g}] V")

    def _unit_fault(self, status: int, echo: int) -> str | None:
        if not self._history:
            return None   # nothing written on this connection yet
        enabled = None
        for hb, enable in self._history:
            if hb == echo:
                enabled = enable
        if enabled is None:
            return (f"heartbeat echo stale: the I/O unit echoes {echo} in input register "
                    f"{self.map.heartbeat_echo_register}, the console last wrote {self._heartbeat}")
        if not enabled:
            return None
        if status & STATUS_WATCHDOG_TRIPPED:
            return (f"the I/O unit's watchdog has tripped (status register {self.map.status_register} = "
                    f"0x{status:04x}): the unit zeroed and disabled the valves")
        if not status & STATUS_VALVES_ENABLED:
            return (f"valves disabled at the I/O unit while driving (status register "
                    f"{self.map.status_register} = 0x{status:04x}, bit 1 clear)")
        return None

    # ------------------------------------------------------------------ writing
    def _send(self, enable: bool, raw_valves) -> None:
        if not self._connected:
            return
        self._heartbeat = (self._heartbeat + 1) & 0xFFFF
        block = [0] * self._out_n
        for i, r in zip(self._valve_i, raw_valves):
            block[i] = to_register(r)
        block[self._enable_i] = 1 if enable else 0
        block[self._hb_i] = self._heartbeat
        self._history.append((self._heartbeat, enable))
        _, fault = self._transaction(
            f"write of {self._out_desc}",
            lambda: self._client.write_registers(self._out_lo, block, device_id=self.unit))
        if fault is not None and self._pending_fault is None:
            self._pending_fault = fault

    def write(self, u: np.ndarray) -> None:
        """Write six valve voltages u, shape (6,), V, with the next heartbeat; enable = 1 unless
        every u_i is zero.

        A wrong shape, a non-finite value or |u_i| > u_max_v: ``safe()`` is written instead and
        ValueError raised (nothing clipped, no NaN reaches a valve). A link fault is reported by
        the next ``read()``.
        """
        if self._closed:
            raise RuntimeError("ModbusTcpDriver is closed")
        arr = np.asarray(u, dtype=float)
        if arr.shape != (6,):
            problem = f"valve voltages must have shape (6,), got {arr.shape}"
        elif not np.all(np.isfinite(arr)):
            bad = [i + 1 for i in np.flatnonzero(~np.isfinite(arr))]
            problem = f"valve voltages of links {bad} are not finite: {arr.tolist()} V"
        elif np.any(np.abs(arr) > self.u_max_v):
            bad = [i + 1 for i in np.flatnonzero(np.abs(arr) > self.u_max_v)]
            problem = f"valve voltages of links {bad} exceed ±{self.u_max_v:g} V: {arr.tolist()} V"
        else:
            raw = np.rint((arr - self._valve_offset) / self._valve_scale).astype(np.int64)
            driving = bool(np.any(arr != 0.0))
            with self._lock:
                if driving:
                    self._off = False
                self._stats["writes"] += 1
                self._send(driving, raw.tolist())
            return
        self._stats["refused_commands"] += 1
        self.safe()
        raise ValueError(problem + "; enable = 0 written instead")

    def safe(self) -> None:
        """Zero valves with enable = 0 (the unit zeroes and disables its valve outputs)."""
        if self._closed:
            return
        raw = np.rint(-self._valve_offset / self._valve_scale).astype(np.int64).tolist()
        with self._lock:
            self._off = True
            self._stats["safe_writes"] += 1
            self._send(False, raw)

    # ------------------------------------------------------------------ the rest
    @property
    def connected(self) -> bool:
        return self._connected

    def stats(self) -> dict:
        """Counters since construction, the last round trip (s) and the connection state."""
        out = dict(self._stats)
        out.update(connected=self._connected, lost=self._lost, last_rtt_s=self._last_rtt,
                   heartbeat=self._heartbeat, url=self.url)
        return out

    def close(self) -> None:
        """Make the valves safe, then close the connection (idempotent)."""
        if self._closed:
            return
        try:
            self.safe()
        finally:
            self._closed = True
            with self._lock:
                self._connected = False
                self._client.close()

    def __enter__(self) -> "ModbusTcpDriver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def build_from_url(u, cfg: Config, *, payload=None, initial_pose=None) -> ModbusTcpDriver:
    """The driver of a parsed ``modbus-tcp://HOST[:PORT][?unit=N]`` URL (the registry's builder),
    configured from ``cfg``; payload and initial pose do not apply to hardware."""
    return ModbusTcpDriver.from_config(cfg, u.target, u.port, unit=u.params.get("unit"))
