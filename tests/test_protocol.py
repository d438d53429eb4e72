"""The I/O unit protocol (docs/PROTOCOL.md): byte layout, round trips, authentication, rejection."""
from __future__ import annotations

import hashlib
import hmac
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.hardware.udp import protocol as p
from control_core.hardware.udp.protocol import (CommandMsg, FrameType, HelloMsg, PollMsg, ProtocolError, SensorMsg,
                                           Status, WelcomeMsg, decode, derive_session, encode_command,
                                           encode_hello, encode_poll, encode_sensor, encode_welcome,
                                           frame_type, handshake_key)

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u64 = st.integers(0, 2**64 - 1)
u32 = st.integers(0, 2**32 - 1)
u16 = st.integers(0, 2**16 - 1)
nonce = st.binary(min_size=16, max_size=16)

SHARED = b"test key of the I/O link, 32 b."
HS = handshake_key(SHARED)
KEYS = derive_session(SHARED, b"c" * 16, b"u" * 16, 0xDEADBEEF)


def _sensor(**kw) -> SensorMsg:
    base = dict(seq=7, timestamp_us=1_234_567, boot_id=0xDEADBEEF, cmd_ack=6,
                status=int(Status.ARMED | Status.VALVES_ENABLED), rx_rejected=2, watchdog_trips=1,
                lvdt_v=(0.5, 1.0, 1.5, 2.0, 2.5, 3.0), gyro_v=(0.1, -0.2, 0.3))
    base.update(kw)
    return SensorMsg(**base)


def _with_mac(key: bytes, without_mac: bytes) -> bytes:
    return without_mac + hmac.new(key, without_mac, hashlib.sha256).digest()[:16]


def test_layout_matches_the_document():
    """docs/PROTOCOL.md: header b"STWP", version 2, type, body length; HMAC-SHA256/128 last."""
    cmd = encode_command(KEYS.command, 0x0102030405060708, 9, True, [1.0, -1.0, 0.0, 2.5, -2.5, 10.0])
    assert len(cmd) == p.COMMAND_FRAME_SIZE == 72
    assert cmd[:8] == b"STWP\x02\x02\x30\x00"
    assert cmd[8:16] == bytes(range(8, 0, -1))          # seq, u64 little-endian
    assert cmd[16:24] == b"\x09" + b"\x00" * 7           # sensor_ack
    assert cmd[24:32] == b"\x01" + b"\x00" * 7           # enable + 7 padding bytes
    assert struct.unpack("<6f", cmd[32:56]) == (1.0, -1.0, 0.0, 2.5, -2.5, 10.0)
    assert cmd[56:] == hmac.new(KEYS.command, cmd[:56], hashlib.sha256).digest()[:16]

    sen = encode_sensor(KEYS.sensor, _sensor())
    assert len(sen) == p.SENSOR_FRAME_SIZE == 96
    assert sen[:8] == b"STWP\x02\x01\x48\x00"
    seq, t_us, ack, boot, status, rej, trips = struct.unpack_from("<QQQIHHH", sen, 8)
    assert (seq, t_us, ack, boot, status, rej, trips) == (7, 1_234_567, 6, 0xDEADBEEF, 0x06, 2, 1)
    assert struct.unpack_from("<6f3f", sen, 44) == struct.unpack("<6f3f", struct.pack(
        "<6f3f", 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 0.1, -0.2, 0.3))
    assert sen[80:] == hmac.new(KEYS.sensor, sen[:80], hashlib.sha256).digest()[:16]

    hello = encode_hello(HS, b"n" * 16)
    assert len(hello) == p.HELLO_FRAME_SIZE == 40 and hello[:8] == b"STWP\x02\x03\x10\x00"
    assert hello[8:24] == b"n" * 16
    welcome = encode_welcome(HS, WelcomeMsg(b"n" * 16, b"u" * 16, 5, 0))
    assert len(welcome) == p.WELCOME_FRAME_SIZE == 64 and welcome[:8] == b"STWP\x02\x04\x28\x00"
    poll = encode_poll(KEYS.command, 3, 4)
    assert len(poll) == p.POLL_FRAME_SIZE == 40 and poll[:8] == b"STWP\x02\x05\x10\x00"


def test_keys_are_derived_as_documented():
    """docs/PROTOCOL.md: handshake key = HMAC(K, "STWP2 handshake"); session keys = HMAC(K,
    "STWP2 command"/"STWP2 sensor" ‖ client nonce ‖ unit nonce ‖ boot_id u32 LE)."""
    assert HS == hmac.new(SHARED, b"STWP2 handshake", hashlib.sha256).digest()
    ctx = b"c" * 16 + b"u" * 16 + struct.pack("<I", 0xDEADBEEF)
    assert KEYS.command == hmac.new(SHARED, b"STWP2 command" + ctx, hashlib.sha256).digest()
    assert KEYS.sensor == hmac.new(SHARED, b"STWP2 sensor" + ctx, hashlib.sha256).digest()
    assert KEYS.command != KEYS.sensor
    other = derive_session(SHARED, b"c" * 16, b"v" * 16, 0xDEADBEEF)
    assert other.command != KEYS.command                 # a new unit nonce: new keys
    assert "hidden" in repr(KEYS) and KEYS.command.hex() not in repr(KEYS)


@settings(max_examples=150, deadline=None)
@given(seq=u64, t_us=u64, boot=u32, ack=u64,
       status=st.integers(0, p.KNOWN_STATUS).map(lambda s: s & p.KNOWN_STATUS), rej=u16, trips=u16,
       lvdt=st.lists(f32, min_size=6, max_size=6), gyro=st.lists(f32, min_size=3, max_size=3))
def test_sensor_round_trip(seq, t_us, boot, ack, status, rej, trips, lvdt, gyro):
    """property: decode(encode(m)) == m for every representable SENSOR frame."""
    msg = SensorMsg(seq, t_us, boot, ack, status, rej, trips, tuple(lvdt), tuple(gyro))
    assert decode(encode_sensor(KEYS.sensor, msg), KEYS.sensor) == msg


@settings(max_examples=150, deadline=None)
@given(seq=u64, ack=u64, enable=st.booleans(), valves=st.lists(f32, min_size=6, max_size=6))
def test_command_round_trip(seq, ack, enable, valves):
    """property: decode(encode(m)) == m for every representable COMMAND frame."""
    frame = encode_command(KEYS.command, seq, ack, enable, valves)
    assert decode(frame, KEYS.command) == CommandMsg(seq, ack, enable, tuple(valves))


@given(n1=nonce, n2=nonce, boot=u32, seq=u64, ack=u64)
def test_handshake_and_poll_round_trip(n1, n2, boot, seq, ack):
    """property: decode(encode(m)) == m for HELLO, WELCOME and POLL."""
    assert decode(encode_hello(HS, n1), HS) == HelloMsg(n1)
    assert decode(encode_welcome(HS, WelcomeMsg(n1, n2, boot, 4)), HS) == WelcomeMsg(n1, n2, boot, 4)
    assert decode(encode_poll(KEYS.command, seq, ack), KEYS.command) == PollMsg(seq, ack)


def _frames():
    return {"sensor": (encode_sensor(KEYS.sensor, _sensor()), KEYS.sensor),
            "command": (encode_command(KEYS.command, 3, 2, True, [1.0] * 6), KEYS.command),
            "poll": (encode_poll(KEYS.command, 3, 2), KEYS.command),
            "hello": (encode_hello(HS, b"n" * 16), HS),
            "welcome": (encode_welcome(HS, WelcomeMsg(b"n" * 16, b"u" * 16, 1, 0)), HS)}


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from(["sensor", "command", "poll", "hello", "welcome"]), data=st.data())
def test_any_single_bit_flip_is_rejected(kind, data):
    """property (the MAC covers every byte): a flipped bit anywhere is refused."""
    frame, key = _frames()[kind]
    bit = data.draw(st.integers(0, 8 * len(frame) - 1))
    bad = bytearray(frame)
    bad[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(ProtocolError) as exc:
        decode(bytes(bad), key)
    assert exc.value.reason in {"magic", "version", "type", "length", "mac"}


@pytest.mark.parametrize("kind", ["sensor", "command", "poll", "hello", "welcome"])
def test_a_frame_under_another_key_is_refused(kind):
    """closed form: the right layout with a MAC of another key (a forger without the key, an old
    session, the other direction) is refused with reason "mac"."""
    frame, key = _frames()[kind]
    for wrong in (b"x" * 32, handshake_key(b"another shared key, 32 bytes.."),
                  derive_session(SHARED, b"d" * 16, b"u" * 16, 0xDEADBEEF).command,
                  KEYS.sensor if key == KEYS.command else KEYS.command):
        with pytest.raises(ProtocolError) as exc:
            decode(frame, wrong)
        assert exc.value.reason == "mac"


@pytest.mark.parametrize("mutate, reason", [
    (lambda f: f[:10], "short"),
    (lambda f: f[:-1], "length"),
    (lambda f: f + b"\x00", "length"),
    (lambda f: b"", "short"),
    (lambda f: b"XTWP" + f[4:], "magic"),
    (lambda f: f[:4] + b"\x01" + f[5:], "version"),
    (lambda f: f[:5] + b"\x09" + f[6:], "type"),
    (lambda f: f[:5] + b"\x01" + f[6:], "length"),     # a COMMAND body labelled SENSOR
    (lambda f: f[:6] + b"\x31\x00" + f[8:], "length"),  # wrong declared body length
    (lambda f: f[:-16] + b"\x00" * 16, "mac"),
])
def test_malformed_frames_name_their_reason(mutate, reason):
    """closed form: each documented check refuses its kind of damage, with its reason."""
    frame = encode_command(KEYS.command, 3, 2, True, [1.0] * 6)
    with pytest.raises(ProtocolError) as exc:
        decode(mutate(frame), KEYS.command)
    assert exc.value.reason == reason


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("index", [0, 5])
def test_non_finite_values_with_a_valid_mac_are_rejected(value, index):
    """closed form: a well-formed, authentic frame carrying NaN/inf is still refused."""
    valves = [1.0] * 6
    valves[index] = value
    body = struct.pack("<QQB7x6f", 4, 1, 1, *valves)
    frame = _with_mac(KEYS.command, struct.pack("<4sBBH", b"STWP", 2, 2, len(body)) + body)
    with pytest.raises(ProtocolError, match=rf"valves_v\[{index}\]") as exc:
        decode(frame, KEYS.command)
    assert exc.value.reason == "non_finite"

    values = [0.5] * 9
    values[6 + index % 3] = value
    body = struct.pack("<QQQIHHH2x6f3f", 1, 10, 0, 1, 0, 0, 0, *values)
    frame = _with_mac(KEYS.sensor, struct.pack("<4sBBH", b"STWP", 2, 1, len(body)) + body)
    with pytest.raises(ProtocolError, match=rf"gyro_v\[{index % 3}\]") as exc:
        decode(frame, KEYS.sensor)
    assert exc.value.reason == "non_finite"


def test_field_values_outside_their_definition_are_rejected():
    """closed form: enable must be 0/1, status has no undefined bits, WELCOME's reserved word is 0."""
    body = struct.pack("<QQB7x6f", 4, 1, 2, *([0.0] * 6))
    with pytest.raises(ProtocolError, match="enable") as exc:
        decode(_with_mac(KEYS.command, struct.pack("<4sBBH", b"STWP", 2, 2, len(body)) + body), KEYS.command)
    assert exc.value.reason == "field"
    body = struct.pack("<QQQIHHH2x6f3f", 1, 10, 0, 1, 0x8000, 0, 0, *([0.0] * 9))
    with pytest.raises(ProtocolError, match="status") as exc:
        decode(_with_mac(KEYS.sensor, struct.pack("<4sBBH", b"STWP", 2, 1, len(body)) + body), KEYS.sensor)
    assert exc.value.reason == "field"
    body = struct.pack("<16s16sIHH", b"n" * 16, b"u" * 16, 1, 0, 7)
    with pytest.raises(ProtocolError, match="reserved") as exc:
        decode(_with_mac(HS, struct.pack("<4sBBH", b"STWP", 2, 4, len(body)) + body), HS)
    assert exc.value.reason == "field"


def test_frame_type_checks_the_header_only():
    """closed form: frame_type names the type of a well-formed datagram without a key (a receiver
    chooses the key from it); the MAC is checked by decode."""
    for kind, (frame, _key) in _frames().items():
        assert frame_type(frame) is FrameType[kind.upper()]
    assert frame_type(encode_command(b"y" * 32, 1, 0, True, [0.0] * 6)) is FrameType.COMMAND


@pytest.mark.parametrize("valves", [
    [math.nan, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, math.inf], [0, 0, 1e39, 0, 0, 0]])
def test_encoder_refuses_values_that_are_not_finite_float32(valves):
    """closed form: NaN, inf, and 1e39 (inf as float32) never leave the encoder."""
    with pytest.raises(ProtocolError) as exc:
        encode_command(KEYS.command, 1, 0, True, valves)
    assert exc.value.reason == "non_finite"


def test_encoder_refuses_wrong_counts_ranges_and_keys():
    """closed form: six valves, nine sensor values, u64 sequence numbers, 16-byte nonces, a
    shared key of at least 16 bytes (the message never shows the key)."""
    with pytest.raises(ProtocolError, match="expected 6"):
        encode_command(KEYS.command, 1, 0, True, [0.0] * 5)
    with pytest.raises(ProtocolError, match="seq"):
        encode_command(KEYS.command, 2**64, 0, True, [0.0] * 6)
    with pytest.raises(ProtocolError, match="seq"):
        encode_command(KEYS.command, -1, 0, True, [0.0] * 6)
    with pytest.raises(ProtocolError, match="gyro_v"):
        encode_sensor(KEYS.sensor, _sensor(gyro_v=(0.0, 0.0)))
    with pytest.raises(ProtocolError, match="status"):
        encode_sensor(KEYS.sensor, _sensor(status=0x100))
    with pytest.raises(ProtocolError, match="16 bytes"):
        encode_hello(HS, b"short")
    with pytest.raises(ProtocolError, match="at least 16") as exc:
        handshake_key(b"secret-15-bytes")
    assert "secret" not in str(exc.value)
    with pytest.raises(ProtocolError, match="bytes"):
        derive_session("text key, not bytes", b"c" * 16, b"u" * 16, 1)


def test_counters_wrap_at_u16():
    """closed form: rx_rejected and watchdog_trips are sent modulo 65536."""
    frame = encode_sensor(KEYS.sensor, _sensor(rx_rejected=65537, watchdog_trips=65536))
    msg = decode(frame, KEYS.sensor)
    assert msg.rx_rejected == 1 and msg.watchdog_trips == 0


def test_float32_rounding_is_below_the_sensor_resolution():
    """closed form: float32 keeps an LVDT reading at full scale (10 V = 50 cm) to < 1e-6 V,
    i.e. 5e-6 cm, far below the 12-bit ADC count (0.024 cm)."""
    lvdt = tuple(np.linspace(0.0, 10.0, 6) + 1e-3 / 3)
    back = decode(encode_sensor(KEYS.sensor, _sensor(lvdt_v=lvdt)), KEYS.sensor).lvdt_v
    assert np.max(np.abs(np.array(back) - np.array(lvdt))) < 1e-6


def test_link_events_log_the_first_of_each_kind_then_throttle(caplog):
    """closed form: the first refusal of a kind is a WARNING at once; more of the same kind within
    the interval are counted without a WARNING; another kind gets its own first WARNING."""
    import logging

    events = p.LinkEvents(logging.getLogger("test.link"), "I/O link (test)", every_s=60.0)
    with caplog.at_level(logging.DEBUG, logger="test.link"):
        for _ in range(50):
            events.note("bad_mac", "a datagram with a bad MAC")
        events.note("foreign", "a datagram from elsewhere")
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert [r.getMessage().split("[")[1] for r in warnings] == ["bad_mac, 1 so far]", "foreign, 1 so far]"]
    assert events.counts == {"bad_mac": 50, "foreign": 1}
