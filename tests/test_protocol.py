"""The I/O unit protocol (docs/PROTOCOL.md): byte layout, round trips, corruption rejection."""
from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.drivers import protocol as p
from control_core.drivers.protocol import (CommandMsg, HelloMsg, ProtocolError, SensorMsg, Status,
                                           decode, encode_command, encode_hello, encode_sensor,
                                           seq_diff)

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u32 = st.integers(0, 2**32 - 1)
u16 = st.integers(0, 2**16 - 1)


def _sensor(**kw) -> SensorMsg:
    base = dict(seq=7, timestamp_us=1_234_567, boot_id=0xDEADBEEF, cmd_ack=6,
                status=int(Status.ARMED | Status.VALVES_ENABLED), rx_rejected=2, watchdog_trips=1,
                lvdt_v=(0.5, 1.0, 1.5, 2.0, 2.5, 3.0), gyro_v=(0.1, -0.2, 0.3))
    base.update(kw)
    return SensorMsg(**base)


def _with_crc(body_without_crc: bytes) -> bytes:
    return body_without_crc + struct.pack("<I", zlib.crc32(body_without_crc))


def test_layout_matches_the_document():
    """docs/PROTOCOL.md: header b"STWP", version 1, type, body length; CRC-32 (zlib) last."""
    cmd = encode_command(0x01020304, 9, True, [1.0, -1.0, 0.0, 2.5, -2.5, 10.0])
    assert len(cmd) == p.COMMAND_FRAME_SIZE == 48
    assert cmd[:8] == b"STWP\x01\x02\x24\x00"
    assert cmd[8:12] == b"\x04\x03\x02\x01"          # seq, u32 little-endian
    assert cmd[12:16] == b"\x09\x00\x00\x00"         # sensor_ack
    assert cmd[16:20] == b"\x01\x00\x00\x00"         # enable + 3 padding bytes
    assert struct.unpack("<6f", cmd[20:44]) == (1.0, -1.0, 0.0, 2.5, -2.5, 10.0)
    assert struct.unpack("<I", cmd[44:])[0] == zlib.crc32(cmd[:44])

    sen = encode_sensor(_sensor())
    assert len(sen) == p.SENSOR_FRAME_SIZE == 76
    assert sen[:8] == b"STWP\x01\x01\x40\x00"
    seq, t_us, boot, ack, status, rej, trips = struct.unpack_from("<IQIIHHH", sen, 8)
    assert (seq, t_us, boot, ack, status, rej, trips) == (7, 1_234_567, 0xDEADBEEF, 6, 0x06, 2, 1)
    assert struct.unpack_from("<6f3f", sen, 36) == struct.unpack("<6f3f", struct.pack(
        "<6f3f", 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 0.1, -0.2, 0.3))

    hello = encode_hello(42)
    assert len(hello) == p.HELLO_FRAME_SIZE == 20
    assert hello[:8] == b"STWP\x01\x03\x08\x00"


@settings(max_examples=200, deadline=None)
@given(seq=u32, t_us=st.integers(0, 2**64 - 1), boot=u32, ack=u32,
       status=st.integers(0, p.KNOWN_STATUS).map(lambda s: s & p.KNOWN_STATUS), rej=u16, trips=u16,
       lvdt=st.lists(f32, min_size=6, max_size=6), gyro=st.lists(f32, min_size=3, max_size=3))
def test_sensor_round_trip(seq, t_us, boot, ack, status, rej, trips, lvdt, gyro):
    """property: decode(encode(m)) == m for every representable SENSOR frame."""
    msg = SensorMsg(seq, t_us, boot, ack, status, rej, trips, tuple(lvdt), tuple(gyro))
    assert decode(encode_sensor(msg)) == msg


@settings(max_examples=200, deadline=None)
@given(seq=u32, ack=u32, enable=st.booleans(), valves=st.lists(f32, min_size=6, max_size=6))
def test_command_round_trip(seq, ack, enable, valves):
    """property: decode(encode(m)) == m for every representable COMMAND frame."""
    assert decode(encode_command(seq, ack, enable, valves)) == CommandMsg(seq, ack, enable, tuple(valves))


@given(session=u32)
def test_hello_round_trip(session):
    """property: decode(encode(m)) == m for HELLO."""
    assert decode(encode_hello(session)) == HelloMsg(session)


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from(["sensor", "command", "hello"]), data=st.data())
def test_any_single_bit_flip_is_rejected(kind, data):
    """property (CRC-32 detects every single-bit error): a flipped bit anywhere is refused."""
    frame = {"sensor": encode_sensor(_sensor()), "command": encode_command(3, 2, True, [1.0] * 6),
             "hello": encode_hello(5)}[kind]
    bit = data.draw(st.integers(0, 8 * len(frame) - 1))
    bad = bytearray(frame)
    bad[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(ProtocolError) as exc:
        decode(bytes(bad))
    assert exc.value.reason in {"magic", "version", "type", "length", "crc"}


@pytest.mark.parametrize("mutate, reason", [
    (lambda f: f[:10], "short"),
    (lambda f: f[:-1], "length"),
    (lambda f: f + b"\x00", "length"),
    (lambda f: b"", "short"),
    (lambda f: b"XTWP" + f[4:], "magic"),
    (lambda f: _with_crc(f[:4] + b"\x02" + f[5:-4]), "version"),
    (lambda f: _with_crc(f[:5] + b"\x09" + f[6:-4]), "type"),
    (lambda f: _with_crc(f[:5] + b"\x01" + f[6:-4]), "length"),     # a COMMAND body labelled SENSOR
    (lambda f: _with_crc(f[:6] + b"\x25\x00" + f[8:-4]), "length"),  # wrong declared body length
    (lambda f: f[:-4] + b"\x00\x00\x00\x00", "crc"),
])
def test_malformed_frames_name_their_reason(mutate, reason):
    """closed form: each documented check refuses its kind of damage, with its reason."""
    frame = encode_command(3, 2, True, [1.0] * 6)
    with pytest.raises(ProtocolError) as exc:
        decode(mutate(frame))
    assert exc.value.reason == reason


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("index", [0, 5])
def test_non_finite_values_with_a_valid_crc_are_rejected(value, index):
    """closed form: a well-formed frame (good CRC) carrying NaN/inf is still refused."""
    valves = [1.0] * 6
    valves[index] = value
    body = struct.pack("<IIB3x6f", 4, 1, 1, *valves)
    frame = _with_crc(struct.pack("<4sBBH", b"STWP", 1, 2, len(body)) + body)
    with pytest.raises(ProtocolError, match=rf"valves_v\[{index}\]") as exc:
        decode(frame)
    assert exc.value.reason == "non_finite"

    values = [0.5] * 9
    values[6 + index % 3] = value
    body = struct.pack("<IQIIHHH2x6f3f", 1, 10, 1, 0, 0, 0, 0, *values)
    frame = _with_crc(struct.pack("<4sBBH", b"STWP", 1, 1, len(body)) + body)
    with pytest.raises(ProtocolError, match=rf"gyro_v\[{index % 3}\]") as exc:
        decode(frame)
    assert exc.value.reason == "non_finite"


def test_field_values_outside_their_definition_are_rejected():
    """closed form: enable must be 0/1, status has no undefined bits, HELLO's reserved word is 0."""
    body = struct.pack("<IIB3x6f", 4, 1, 2, *([0.0] * 6))
    with pytest.raises(ProtocolError, match="enable") as exc:
        decode(_with_crc(struct.pack("<4sBBH", b"STWP", 1, 2, len(body)) + body))
    assert exc.value.reason == "field"
    body = struct.pack("<IQIIHHH2x6f3f", 1, 10, 1, 0, 0x8000, 0, 0, *([0.0] * 9))
    with pytest.raises(ProtocolError, match="status") as exc:
        decode(_with_crc(struct.pack("<4sBBH", b"STWP", 1, 1, len(body)) + body))
    assert exc.value.reason == "field"
    body = struct.pack("<II", 1, 7)
    with pytest.raises(ProtocolError, match="reserved") as exc:
        decode(_with_crc(struct.pack("<4sBBH", b"STWP", 1, 3, len(body)) + body))
    assert exc.value.reason == "field"


@pytest.mark.parametrize("valves", [
    [math.nan, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, math.inf], [0, 0, 1e39, 0, 0, 0]])
def test_encoder_refuses_values_that_are_not_finite_float32(valves):
    """closed form: NaN, inf, and 1e39 (inf as float32) never leave the encoder."""
    with pytest.raises(ProtocolError) as exc:
        encode_command(1, 0, True, valves)
    assert exc.value.reason == "non_finite"


def test_encoder_refuses_wrong_counts_and_ranges():
    """closed form: six valves, nine sensor values, u32 sequence numbers."""
    with pytest.raises(ProtocolError, match="expected 6"):
        encode_command(1, 0, True, [0.0] * 5)
    with pytest.raises(ProtocolError, match="seq"):
        encode_command(2**32, 0, True, [0.0] * 6)
    with pytest.raises(ProtocolError, match="seq"):
        encode_command(-1, 0, True, [0.0] * 6)
    with pytest.raises(ProtocolError, match="gyro_v"):
        encode_sensor(_sensor(gyro_v=(0.0, 0.0)))
    with pytest.raises(ProtocolError, match="status"):
        encode_sensor(_sensor(status=0x100))


def test_counters_wrap_at_u16():
    """closed form: rx_rejected and watchdog_trips are sent modulo 65536."""
    assert decode(encode_sensor(_sensor(rx_rejected=65537, watchdog_trips=65536))).rx_rejected == 1


def test_seq_diff_wraps_around():
    """closed form (RFC 1982 serial arithmetic): 0 follows 2³²−1."""
    assert seq_diff(5, 3) == 2
    assert seq_diff(3, 5) == -2
    assert seq_diff(0, 2**32 - 1) == 1
    assert seq_diff(2**32 - 1, 0) == -1
    assert seq_diff(7, 7) == 0


def test_float32_rounding_is_below_the_sensor_resolution():
    """closed form: float32 keeps an LVDT reading at full scale (10 V = 50 cm) to < 1e-6 V,
    i.e. 5e-6 cm, far below the 12-bit ADC count (0.024 cm)."""
    lvdt = tuple(np.linspace(0.0, 10.0, 6) + 1e-3 / 3)
    back = decode(encode_sensor(_sensor(lvdt_v=lvdt))).lvdt_v
    assert np.max(np.abs(np.array(back) - np.array(lvdt))) < 1e-6
