"""The I/O unit protocol: authenticated binary frames between the controller and the I/O unit.

Pure ``struct`` + ``hmac`` encode/decode, no sockets (the controller's side is the ``udp``
package, the I/O unit stand-in ``emulator.py``). The byte layout, the handshake, the meaning of every field
and the I/O unit's behaviour (watchdog, enable flag, binding, lockstep) are documented in
``docs/PROTOCOL.md``.

Every frame is little-endian::

    header  magic b"STWP" (4) | version u8 (2) | type u8 | body length u16    8 bytes
    body    per type
    mac     HMAC-SHA256 of header + body, first 16 bytes                     16 bytes

HELLO and WELCOME (the handshake) are authenticated with a key derived from the shared key;
SENSOR, COMMAND and POLL with the session keys derived from the shared key and both sides'
nonces (:func:`derive_session`), so a frame of one session is worthless in any other.

Units: valve and sensor values in V (float32 on the wire), timestamps in µs (u64).
"""
from __future__ import annotations

import hmac
import logging
import math
import struct
import time
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from ...errors import ControlCoreError

__all__ = [
    "MAGIC", "VERSION", "MAC_SIZE", "NONCE_SIZE", "MIN_KEY_BYTES", "HEADER_SIZE", "SEQ_MAX", "F32_MAX", "U16_MOD",
    "FrameType", "FRAME_SIZE", "SENSOR_FRAME_SIZE", "COMMAND_FRAME_SIZE", "HELLO_FRAME_SIZE", "WELCOME_FRAME_SIZE",
    "POLL_FRAME_SIZE", "MAX_FRAME_SIZE", "Status", "WATCHDOG_TRIPPED", "VALVES_ENABLED", "ARMED", "LOCKSTEP",
    "COMMAND_REJECTED", "KNOWN_STATUS", "ProtocolError", "SensorMsg", "CommandMsg", "PollMsg", "HelloMsg",
    "WelcomeMsg", "Message", "handshake_key", "SessionKeys", "derive_session", "check_key", "encode_sensor",
    "encode_command", "encode_poll", "encode_hello", "encode_welcome", "frame_type", "verify", "decode",
    "decode_fields", "LinkEvents",
]

MAGIC = b"STWP"
VERSION = 2

MAC_SIZE = 16           # bytes of HMAC-SHA256 kept (128 bits)
NONCE_SIZE = 16         # bytes of each handshake nonce
MIN_KEY_BYTES = 16      # the shortest shared key accepted

_HEADER = struct.Struct("<4sBBH")
# seq, t_us, cmd_ack, boot_id, status, rx_rejected, watchdog_trips, reserved(2), 6 LVDT V, 3 gyro V
_SENSOR = struct.Struct("<QQQIHHH2x6f3f")
# seq, sensor_ack, enable, reserved(7), 6 valve V
_COMMAND = struct.Struct("<QQB7x6f")
# client nonce
_HELLO = struct.Struct("<16s")
# client nonce, unit nonce, boot_id, status, reserved u16 (must be 0)
_WELCOME = struct.Struct("<16s16sIHH")
# seq, sensor_ack
_POLL = struct.Struct("<QQ")

HEADER_SIZE = _HEADER.size
SEQ_MAX = (1 << 64) - 1   # sequence numbers are u64 and never wrap within a session
F32_MAX = 3.4028234663852886e38  # largest finite float32
U16_MOD = 1 << 16


class FrameType(IntEnum):
    """Frame types (header byte 5)."""

    SENSOR = 1   # I/O unit → controller, once per I/O unit period (session key)
    COMMAND = 2  # controller → I/O unit, once per control cycle (session key)
    HELLO = 3    # controller → I/O unit: start a session (handshake key)
    WELCOME = 4  # I/O unit → controller: the answer to a HELLO (handshake key)
    POLL = 5     # controller → I/O unit: "send me SENSOR frames" (session key; no valve effect)


_BODY = {FrameType.SENSOR: _SENSOR, FrameType.COMMAND: _COMMAND, FrameType.HELLO: _HELLO,
         FrameType.WELCOME: _WELCOME, FrameType.POLL: _POLL}
FRAME_SIZE = {kind: HEADER_SIZE + body.size + MAC_SIZE for kind, body in _BODY.items()}

SENSOR_FRAME_SIZE = FRAME_SIZE[FrameType.SENSOR]     # 96 bytes
COMMAND_FRAME_SIZE = FRAME_SIZE[FrameType.COMMAND]   # 72 bytes
HELLO_FRAME_SIZE = FRAME_SIZE[FrameType.HELLO]       # 40 bytes
WELCOME_FRAME_SIZE = FRAME_SIZE[FrameType.WELCOME]   # 64 bytes
POLL_FRAME_SIZE = FRAME_SIZE[FrameType.POLL]         # 40 bytes
MAX_FRAME_SIZE = SENSOR_FRAME_SIZE

_HEADERS = {kind: _HEADER.pack(MAGIC, VERSION, int(kind), body.size) for kind, body in _BODY.items()}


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
    ``type``, ``length``, ``mac`` (its MAC does not verify with the key it must carry),
    ``non_finite``, ``field`` (a field outside its documented values), ``encode`` (refused while
    encoding)."""

    REASONS = ("short", "magic", "version", "type", "length", "mac", "non_finite", "field", "encode")

    def __init__(self, message: str, reason: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class SensorMsg:
    """SENSOR frame (I/O unit → controller).

    seq : u64, +1 per SENSOR frame the I/O unit sends, from 1 at its boot (gaps = frames lost).
    timestamp_us : u64, µs on the I/O unit's clock at sampling (in lockstep: simulated time).
    boot_id : u32, random at I/O unit start (also bound into the session keys).
    cmd_ack : u64, seq of the last COMMAND of this session applied (0: none yet).
    status : u16, :class:`Status` flags.
    rx_rejected : u16, datagrams the unit rejected since boot (wraps at 65536).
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

    seq : u64, strictly increasing within a session, shared with POLL (a frame not newer than
        the last accepted one is ignored).
    sensor_ack : u64, seq of the last SENSOR frame the controller received (0: none).
    enable : bool (u8 0/1 on the wire); False → the unit zeroes its valve outputs.
    valves_v : 6 floats, V; valve amplifier inputs u_1..u_6, finite.
    """

    seq: int
    sensor_ack: int
    enable: bool
    valves_v: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class PollMsg:
    """POLL frame (controller → I/O unit): "this session is alive, send SENSOR frames here"; in
    lockstep also "send the latest sample again". No effect on the valves or the watchdog.
    ``seq`` shares the COMMAND sequence; ``sensor_ack`` as in COMMAND."""

    seq: int
    sensor_ack: int


@dataclass(frozen=True, slots=True)
class HelloMsg:
    """HELLO frame (controller → I/O unit): opens a session. ``nonce`` (16 random bytes, new for
    every HELLO) makes the session keys fresh."""

    nonce: bytes


@dataclass(frozen=True, slots=True)
class WelcomeMsg:
    """WELCOME frame (I/O unit → controller), the answer to one HELLO.

    client_nonce : the HELLO's nonce, echoed (a WELCOME for another HELLO is refused).
    unit_nonce : 16 random bytes of the unit, new for every WELCOME.
    boot_id : u32, the unit's boot id (a change between sessions: the unit restarted).
    status : u16, :class:`Status` flags at the time of the answer.
    """

    client_nonce: bytes
    unit_nonce: bytes
    boot_id: int
    status: int


Message = SensorMsg | CommandMsg | PollMsg | HelloMsg | WelcomeMsg


# ---------------------------------------------------------------------- keys

def _hmac(key: bytes, data) -> bytes:
    return hmac.digest(key, data, "sha256")


def handshake_key(shared_key: bytes) -> bytes:
    """The key of HELLO and WELCOME frames, derived from the shared key (32 bytes)."""
    check_key(shared_key)
    return _hmac(shared_key, b"STWP2 handshake")


@dataclass(frozen=True, slots=True)
class SessionKeys:
    """The two keys of one session: ``command`` (controller → unit: COMMAND, POLL) and
    ``sensor`` (unit → controller: SENSOR). Different keys per direction, so a frame can never
    be reflected back to its sender."""

    command: bytes
    sensor: bytes

    def __repr__(self) -> str:  # never print key material
        return "SessionKeys(<hidden>)"


def derive_session(shared_key: bytes, client_nonce: bytes, unit_nonce: bytes, boot_id: int) -> SessionKeys:
    """Session keys from the shared key, both nonces and the unit's boot id (HMAC-SHA256)."""
    check_key(shared_key)
    if len(client_nonce) != NONCE_SIZE or len(unit_nonce) != NONCE_SIZE:
        raise ProtocolError(f"nonces must be {NONCE_SIZE} bytes", "encode")
    ctx = client_nonce + unit_nonce + struct.pack("<I", boot_id)
    return SessionKeys(command=_hmac(shared_key, b"STWP2 command" + ctx),
                       sensor=_hmac(shared_key, b"STWP2 sensor" + ctx))


def check_key(key) -> bytes:
    """The shared key as bytes; ProtocolError (reason ``encode``) when it is missing or shorter
    than MIN_KEY_BYTES. The message never contains the key."""
    if not isinstance(key, (bytes, bytearray)):
        raise ProtocolError(f"the I/O link key must be bytes, got {type(key).__name__}", "encode")
    if len(key) < MIN_KEY_BYTES:
        raise ProtocolError(f"the I/O link key has {len(key)} bytes; at least {MIN_KEY_BYTES} are needed",
                            "encode")
    return bytes(key)


# ---------------------------------------------------------------------- encoding

def _frame(kind: FrameType, key: bytes, body: bytes) -> bytes:
    data = _HEADERS[kind] + body
    return data + _hmac(key, data)[:MAC_SIZE]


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


def _nonce(value, name: str) -> bytes:
    if not isinstance(value, (bytes, bytearray)) or len(value) != NONCE_SIZE:
        raise ProtocolError(f"{name} must be {NONCE_SIZE} bytes", "encode")
    return bytes(value)


def encode_sensor(key: bytes, msg: SensorMsg) -> bytes:
    """SENSOR frame bytes (96), MAC'd with the session's sensor key. Raises ProtocolError."""
    lvdt = _finite(msg.lvdt_v, 6, "lvdt_v")
    gyro = _finite(msg.gyro_v, 3, "gyro_v")
    if int(msg.status) & ~KNOWN_STATUS:
        raise ProtocolError(f"status 0x{int(msg.status):04x} has undefined bits", "encode")
    body = _SENSOR.pack(_u(msg.seq, 64, "seq"), _u(msg.timestamp_us, 64, "timestamp_us"),
                        _u(msg.cmd_ack, 64, "cmd_ack"), _u(msg.boot_id, 32, "boot_id"),
                        int(msg.status), int(msg.rx_rejected) % U16_MOD,
                        int(msg.watchdog_trips) % U16_MOD, *lvdt, *gyro)
    return _frame(FrameType.SENSOR, key, body)


def encode_command(key: bytes, seq: int, sensor_ack: int, enable: bool, valves_v) -> bytes:
    """COMMAND frame bytes (72), MAC'd with the session's command key. valves_v: 6 finite
    values, V. Raises ProtocolError."""
    valves = _finite(valves_v, 6, "valves_v")
    body = _COMMAND.pack(_u(seq, 64, "seq"), _u(sensor_ack, 64, "sensor_ack"), 1 if enable else 0, *valves)
    return _frame(FrameType.COMMAND, key, body)


def encode_poll(key: bytes, seq: int, sensor_ack: int) -> bytes:
    """POLL frame bytes (40), MAC'd with the session's command key."""
    return _frame(FrameType.POLL, key, _POLL.pack(_u(seq, 64, "seq"), _u(sensor_ack, 64, "sensor_ack")))


def encode_hello(key: bytes, nonce: bytes) -> bytes:
    """HELLO frame bytes (40), MAC'd with the handshake key."""
    return _frame(FrameType.HELLO, key, _HELLO.pack(_nonce(nonce, "nonce")))


def encode_welcome(key: bytes, msg: WelcomeMsg) -> bytes:
    """WELCOME frame bytes (64), MAC'd with the handshake key."""
    if int(msg.status) & ~KNOWN_STATUS:
        raise ProtocolError(f"status 0x{int(msg.status):04x} has undefined bits", "encode")
    return _frame(FrameType.WELCOME, key, _WELCOME.pack(
        _nonce(msg.client_nonce, "client_nonce"), _nonce(msg.unit_nonce, "unit_nonce"),
        _u(msg.boot_id, 32, "boot_id"), int(msg.status), 0))


# ---------------------------------------------------------------------- decoding

def frame_type(data) -> FrameType:
    """The type of a datagram whose header and size are valid (the MAC is not checked yet: a
    receiver uses the type to choose the key). Raises ProtocolError naming the first failure:
    ``short``, ``magic``, ``version``, ``type``, ``length``."""
    n = len(data)
    if n < HEADER_SIZE + MAC_SIZE:
        raise ProtocolError(f"datagram of {n} bytes is shorter than a header and MAC", "short")
    magic, version, ftype, body_len = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {bytes(magic)!r} (expected {MAGIC!r})", "magic")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version} not supported (this is {VERSION})", "version")
    try:
        kind = FrameType(ftype)
    except ValueError:
        raise ProtocolError(f"unknown frame type {ftype}", "type") from None
    size = _BODY[kind].size
    if body_len != size or n != HEADER_SIZE + size + MAC_SIZE:
        raise ProtocolError(
            f"{kind.name} frame: body length {body_len} in a {n}-byte datagram "
            f"(expected {size} in {HEADER_SIZE + size + MAC_SIZE})", "length")
    return kind


def verify(data, key: bytes) -> bool:
    """True when the datagram's MAC is the one ``key`` gives (constant-time comparison).
    The datagram must have passed :func:`frame_type`."""
    mv = memoryview(data)
    return hmac.compare_digest(_hmac(key, mv[:-MAC_SIZE])[:MAC_SIZE], mv[-MAC_SIZE:])


def decode(data, key: bytes, kind: FrameType | None = None) -> Message:
    """Decode and validate one datagram with ``key``.

    Checks, in order: size, magic, version, type, body length (against the type and the
    datagram size), the MAC, then the fields (finite floats, enable 0/1, no undefined status
    bits, reserved words zero; padding bytes are ignored). Raises :class:`ProtocolError` naming
    the first failure. ``kind``: the type already found by :func:`frame_type` (skips it).
    """
    if kind is None:
        kind = frame_type(data)
    if not verify(data, key):
        raise ProtocolError(f"{kind.name} frame: MAC does not verify", "mac")
    return decode_fields(data, kind)


def decode_fields(data, kind: FrameType) -> Message:
    """The message of a datagram whose header and MAC were checked; ProtocolError
    (``non_finite``, ``field``) for a field outside its definition."""
    fields = _BODY[kind].unpack_from(data, HEADER_SIZE)
    if kind is FrameType.SENSOR:
        values = fields[7:]
        _check_finite(values, ("lvdt_v",) * 6 + ("gyro_v",) * 3, (0, 1, 2, 3, 4, 5, 0, 1, 2))
        if fields[4] & ~KNOWN_STATUS:
            raise ProtocolError(f"SENSOR frame: status 0x{fields[4]:04x} has undefined bits", "field")
        return SensorMsg(fields[0], fields[1], fields[3], fields[2], fields[4], fields[5], fields[6],
                         values[:6], values[6:])
    if kind is FrameType.COMMAND:
        values = fields[3:]
        _check_finite(values, ("valves_v",) * 6, range(6))
        if fields[2] not in (0, 1):
            raise ProtocolError(f"COMMAND frame: enable = {fields[2]} (must be 0 or 1)", "field")
        return CommandMsg(fields[0], fields[1], bool(fields[2]), values)
    if kind is FrameType.POLL:
        return PollMsg(fields[0], fields[1])
    if kind is FrameType.HELLO:
        return HelloMsg(fields[0])
    if fields[3] & ~KNOWN_STATUS:
        raise ProtocolError(f"WELCOME frame: status 0x{fields[3]:04x} has undefined bits", "field")
    if fields[4] != 0:
        raise ProtocolError("WELCOME frame: reserved field is not zero", "field")
    return WelcomeMsg(fields[0], fields[1], fields[2], fields[3])


def _check_finite(values, names, indices) -> None:
    for v, name, i in zip(values, names, indices):
        if not math.isfinite(v):
            raise ProtocolError(f"{name}[{i}] = {v!r} V is not finite", "non_finite")


# ---------------------------------------------------------------------- link events

class LinkEvents:
    """Counts refused datagrams by kind and logs them: the first of each kind at WARNING at
    once, then at most one WARNING per ``every_s`` per kind, with the count so far (a flood
    cannot flood the log). ``side`` names who is speaking ("controller", "I/O unit")."""

    def __init__(self, logger: logging.Logger, side: str, every_s: float = 10.0):
        self.log = logger
        self.side = side
        self.every_s = every_s
        self.counts: dict[str, int] = {}
        self._last_log: dict[str, float] = {}

    def note(self, kind: str, message: str) -> None:
        n = self.counts.get(kind, 0) + 1
        self.counts[kind] = n
        now = time.monotonic()
        last = self._last_log.get(kind)
        if last is None or now - last >= self.every_s:
            self._last_log[kind] = now
            self.log.warning("%s: %s [%s, %d so far]", self.side, message, kind, n)
        else:
            self.log.debug("%s: %s [%s, %d so far]", self.side, message, kind, n)
