"""The I/O unit protocol: binary frames between the controller and the platform's I/O unit.

Pure ``struct`` encode/decode, no sockets (the transport is in ``udp.py``, the I/O unit stand-in
in ``emulator.py``). The byte layout, the meaning of every field and the I/O unit's behaviour
(watchdog, enable flag, peer address, lockstep) are documented in ``docs/PROTOCOL.md``.

Every frame is little-endian::

    header  magic b"STWP" (4) | version u8 | type u8 | body length u16      8 bytes
    body    per type (SENSOR 64, COMMAND 36, HELLO 8 bytes)
    crc     CRC-32 (zlib/IEEE 802.3) of header + body, u32                4 bytes

Units: valve and sensor values in V (float32 on the wire), timestamps in µs (u64).
"""
from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from ..errors import ControlCoreError

MAGIC = b"STWP"
VERSION = 1

_HEADER = struct.Struct("<4sBBH")
_CRC = struct.Struct("<I")
# seq, t_us, boot_id, cmd_ack, status, rx_rejected, watchdog_trips, reserved(2), 6 LVDT V, 3 gyro V
_SENSOR = struct.Struct("<IQIIHHH2x6f3f")
# seq, sensor_ack, enable, reserved(3), 6 valve V
_COMMAND = struct.Struct("<IIB3x6f")
# session, reserved u32 (must be 0)
_HELLO = struct.Struct("<II")

HEADER_SIZE = _HEADER.size
CRC_SIZE = _CRC.size
SEQ_MOD = 1 << 32
F32_MAX = 3.4028234663852886e38  # largest finite float32
U16_MOD = 1 << 16


class FrameType(IntEnum):
    """Frame types (header byte 5)."""

    SENSOR = 1   # I/O unit → controller, once per I/O unit period
    COMMAND = 2  # controller → I/O unit, once per control cycle
    HELLO = 3    # controller → I/O unit: "send your SENSOR frames to me" (no valve effect)


_BODY = {FrameType.SENSOR: _SENSOR, FrameType.COMMAND: _COMMAND, FrameType.HELLO: _HELLO}

SENSOR_FRAME_SIZE = HEADER_SIZE + _SENSOR.size + CRC_SIZE    # 76 bytes
COMMAND_FRAME_SIZE = HEADER_SIZE + _COMMAND.size + CRC_SIZE  # 48 bytes
HELLO_FRAME_SIZE = HEADER_SIZE + _HELLO.size + CRC_SIZE      # 20 bytes
MAX_FRAME_SIZE = SENSOR_FRAME_SIZE


class Status(IntFlag):
    """Status flags of a SENSOR frame (u16), the I/O unit's state at sampling."""

    WATCHDOG_TRIPPED = 0x01   # no valid new COMMAND for the watchdog time: valves zeroed by the unit
    VALVES_ENABLED = 0x02     # the outputs follow the last COMMAND (enable=1, not tripped)
    ARMED = 0x04              # a valid COMMAND has been received since boot (the watchdog runs)
    LOCKSTEP = 0x08           # the unit advances one period per COMMAND (emulator only)
    COMMAND_REJECTED = 0x10   # one or more frames were rejected since the previous SENSOR frame


# Plain ints of the flags, for the hot paths (IntFlag arithmetic costs ~1 µs per operation).
WATCHDOG_TRIPPED = int(Status.WATCHDOG_TRIPPED)
VALVES_ENABLED = int(Status.VALVES_ENABLED)
ARMED = int(Status.ARMED)
LOCKSTEP = int(Status.LOCKSTEP)
COMMAND_REJECTED = int(Status.COMMAND_REJECTED)
KNOWN_STATUS = int(Status.WATCHDOG_TRIPPED | Status.VALVES_ENABLED | Status.ARMED
                   | Status.LOCKSTEP | Status.COMMAND_REJECTED)


class ProtocolError(ControlCoreError):
    """A frame that must be rejected. ``reason`` is one of: ``short``, ``magic``, ``version``,
    ``type``, ``length``, ``crc``, ``non_finite``, ``field`` (a field outside its documented values),
    ``encode`` (refused while encoding)."""

    REASONS = ("short", "magic", "version", "type", "length", "crc", "non_finite", "field", "encode")

    def __init__(self, message: str, reason: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class SensorMsg:
    """SENSOR frame (I/O unit → controller).

    seq : u32, +1 per SENSOR frame the I/O unit sends, from 1 (gaps = frames lost).
    timestamp_us : u64, µs on the I/O unit's clock at sampling (in lockstep: simulated time).
    boot_id : u32, random at I/O unit start; a change means the unit restarted (seq restarts).
    cmd_ack : u32, seq of the last COMMAND applied (0: none yet).
    status : u16, :class:`Status` flags.
    rx_rejected : u16, frames the unit rejected since boot (wraps at 65536).
    watchdog_trips : u16, watchdog trips since boot (wraps at 65536).
    lvdt_v : 6 floats, V; LVDT outputs, 0.2 V per cm of ξ_i (Table 1).
    gyro_v : 3 floats, V; gyro outputs P, Q, R, ±2.5 V ↔ ±50 °/s (Table 1).
    """

    seq: int
    timestamp_us: int
    boot_id: int
    cmd_ack: int
    status: int
    rx_rejected: int
    watchdog_trips: int
    lvdt_v: tuple[float, ...]
    gyro_v: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class CommandMsg:
    """COMMAND frame (controller → I/O unit).

    seq : u32, +1 per command (commands not newer than the last applied one are ignored).
    sensor_ack : u32, seq of the last SENSOR frame the controller received (0: none).
    enable : bool (u8 0/1 on the wire); False → the unit zeroes its valve outputs.
    valves_v : 6 floats, V; valve amplifier inputs u_1..u_6, finite.
    """

    seq: int
    sensor_ack: int
    enable: bool
    valves_v: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class HelloMsg:
    """HELLO frame (controller → I/O unit): sets the unit's peer address (where SENSOR frames
    go). ``session`` (u32) identifies one controller instance: a new session resets the unit's
    COMMAND sequence tracking."""

    session: int


Message = SensorMsg | CommandMsg | HelloMsg


def seq_diff(a: int, b: int) -> int:
    """Signed distance a − b of two u32 sequence numbers (serial-number arithmetic, RFC 1982):
    positive when a is newer than b, in [−2³¹, 2³¹)."""
    return ((a - b + (1 << 31)) % SEQ_MOD) - (1 << 31)


def _frame(ftype: FrameType, body: bytes) -> bytes:
    head = _HEADER.pack(MAGIC, VERSION, int(ftype), len(body))
    data = head + body
    return data + _CRC.pack(zlib.crc32(data))


def _u(value: int, bits: int, name: str) -> int:
    v = int(value)
    if not 0 <= v < (1 << bits):
        raise ProtocolError(f"{name} = {value} does not fit in u{bits}", "encode")
    return v


def _finite(values, n: int, name: str, unit: str = "V") -> tuple[float, ...]:
    vals = tuple(float(v) for v in values)
    if len(vals) != n:
        raise ProtocolError(f"{name}: expected {n} values, got {len(vals)}", "encode")
    for i, v in enumerate(vals):
        # float32 overflows to inf beyond its largest value: check the value as it will be sent.
        if not math.isfinite(v) or abs(v) > F32_MAX:
            raise ProtocolError(f"{name}[{i}] = {v!r} {unit} is not a finite float32", "non_finite")
    return vals


def encode_sensor(msg: SensorMsg) -> bytes:
    """SENSOR frame bytes (76). Raises ProtocolError (reason ``non_finite``/``encode``)."""
    lvdt = _finite(msg.lvdt_v, 6, "lvdt_v")
    gyro = _finite(msg.gyro_v, 3, "gyro_v")
    if int(msg.status) & ~KNOWN_STATUS:
        raise ProtocolError(f"status 0x{int(msg.status):04x} has undefined bits", "encode")
    body = _SENSOR.pack(_u(msg.seq, 32, "seq"), _u(msg.timestamp_us, 64, "timestamp_us"),
                        _u(msg.boot_id, 32, "boot_id"), _u(msg.cmd_ack, 32, "cmd_ack"),
                        int(msg.status), int(msg.rx_rejected) % U16_MOD,
                        int(msg.watchdog_trips) % U16_MOD, *lvdt, *gyro)
    return _frame(FrameType.SENSOR, body)


def encode_command(seq: int, sensor_ack: int, enable: bool, valves_v) -> bytes:
    """COMMAND frame bytes (48). valves_v: 6 finite values, V. Raises ProtocolError."""
    valves = _finite(valves_v, 6, "valves_v")
    body = _COMMAND.pack(_u(seq, 32, "seq"), _u(sensor_ack, 32, "sensor_ack"),
                         1 if enable else 0, *valves)
    return _frame(FrameType.COMMAND, body)


def encode_hello(session: int) -> bytes:
    """HELLO frame bytes (20)."""
    return _frame(FrameType.HELLO, _HELLO.pack(_u(session, 32, "session"), 0))


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Decode and validate one datagram.

    Checks, in order: size, magic, version, type, body length (against the type and the
    datagram size), CRC-32, then the fields (finite floats, enable 0/1, no undefined status
    bits, HELLO's reserved word zero; padding bytes are ignored). Raises :class:`ProtocolError`
    naming the first failure.
    """
    n = len(data)
    if n < HEADER_SIZE + CRC_SIZE:
        raise ProtocolError(f"datagram of {n} bytes is shorter than a header and CRC", "short")
    magic, version, ftype, body_len = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {bytes(magic)!r} (expected {MAGIC!r})", "magic")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version} not supported (this is {VERSION})", "version")
    try:
        kind = FrameType(ftype)
    except ValueError:
        raise ProtocolError(f"unknown frame type {ftype}", "type") from None
    body_struct = _BODY[kind]
    if body_len != body_struct.size or n != HEADER_SIZE + body_len + CRC_SIZE:
        raise ProtocolError(
            f"{kind.name} frame: body length {body_len} in a {n}-byte datagram "
            f"(expected {body_struct.size} in {HEADER_SIZE + body_struct.size + CRC_SIZE})", "length")
    (crc,) = _CRC.unpack_from(data, HEADER_SIZE + body_len)
    if zlib.crc32(memoryview(data)[:HEADER_SIZE + body_len]) != crc:
        raise ProtocolError(f"{kind.name} frame: CRC-32 mismatch", "crc")
    fields = body_struct.unpack_from(data, HEADER_SIZE)
    if kind is FrameType.SENSOR:
        values = fields[7:]
        _check_finite(values, ("lvdt_v",) * 6 + ("gyro_v",) * 3, (0, 1, 2, 3, 4, 5, 0, 1, 2))
        if fields[4] & ~KNOWN_STATUS:
            raise ProtocolError(f"SENSOR frame: status 0x{fields[4]:04x} has undefined bits", "field")
        return SensorMsg(fields[0], fields[1], fields[2], fields[3], fields[4], fields[5], fields[6],
                         values[:6], values[6:])
    if kind is FrameType.COMMAND:
        values = fields[3:]
        _check_finite(values, ("valves_v",) * 6, range(6))
        if fields[2] not in (0, 1):
            raise ProtocolError(f"COMMAND frame: enable = {fields[2]} (must be 0 or 1)", "field")
        return CommandMsg(fields[0], fields[1], bool(fields[2]), values)
    if fields[1] != 0:
        raise ProtocolError("HELLO frame: reserved field is not zero", "field")
    return HelloMsg(fields[0])


def _check_finite(values, names, indices) -> None:
    for v, name, i in zip(values, names, indices):
        if not math.isfinite(v):
            raise ProtocolError(f"{name}[{i}] = {v!r} V is not finite", "non_finite")
