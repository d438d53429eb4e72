"""The hardware driver and the I/O unit emulator over real UDP sockets on 127.0.0.1.

Two set-ups: a scripted fake I/O unit (a bare test socket sending hand-made SENSOR frames) for
the driver's loss/late/order detection, and the Emulator with a small test platform behind it
for the I/O unit's behaviour (watchdog, enable flag, rejection, lockstep).
"""
from __future__ import annotations

import math
import os
import socket
import struct
import time

import numpy as np
import pytest

from control_core.config import Config
from control_core.hardware.udp import protocol
from control_core.hardware.interface import Driver, SensorFrame
from control_core.hardware.udp.emulator import Emulator
from control_core.hardware.udp.protocol import (CommandMsg, FrameType, HelloMsg, PollMsg, SensorMsg, Status,
                                           WelcomeMsg)
from control_core.hardware.udp import UdpHardwareDriver, parse_udp_url

CFG = Config()
LVDT = 0.2  # V/cm, Table 1
KEY = b"shared key of the test I/O link"
HS = protocol.handshake_key(KEY)


def Driver_(url, timeout=None, **kw):
    """The driver under test with the test link's key."""
    kw.setdefault("key", KEY)
    return UdpHardwareDriver(url, timeout, **kw)


class FakePlant(Driver):
    """Test double of the SimulatorDriver: ξ̇_i = 0.5 cm/s/V · u_i, integrated over one period
    per read() with the valves last written (zero-order hold); LVDT 0.2 V/cm, gyros at zero."""

    def __init__(self, dt: float = 0.01, fail_after: int | None = None):
        self.dt = dt
        self.xi = np.zeros(6)
        self.u = np.zeros(6)
        self.t = 0.0
        self.n = 0
        self.fail_after = fail_after
        self.writes: list[np.ndarray] = []

    def read(self) -> SensorFrame:
        if self.fail_after is not None and self.n >= self.fail_after:
            raise RuntimeError("test plant: link 3 outside its range")
        self.xi = self.xi + 0.5 * self.u * self.dt
        self.t += self.dt
        self.n += 1
        return SensorFrame(self.n, self.t, LVDT * self.xi, np.array([0.01, -0.02, 0.03]))

    def write(self, u) -> None:
        self.u = np.asarray(u, dtype=float).copy()
        self.writes.append(self.u)

    def safe(self) -> None:
        self.write(np.zeros(6))


def wait_for(predicate, timeout: float = 2.0, step: float = 0.001) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return predicate()


class FakeIOUnit:
    """A bare socket playing the I/O unit (with the key): answers the driver's HELLO with a
    WELCOME and sends whatever SENSOR frames the test writes, under the session's key."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.peer = None
        self.keys = None
        self.boot = 1
        self.t0 = time.monotonic()

    @property
    def url(self) -> str:
        return f"udp://127.0.0.1:{self.sock.getsockname()[1]}"

    def recv(self):
        data, addr = self.sock.recvfrom(2048)
        self.peer = addr
        kind = protocol.frame_type(data)
        if kind is FrameType.HELLO:
            return protocol.decode(data, HS)
        return protocol.decode(data, self.keys.command)

    def recv_until(self, kind):
        while True:
            msg = self.recv()
            if isinstance(msg, kind):
                return msg

    def accept(self, boot: int | None = None) -> None:
        """Wait for a HELLO and answer it: a new session (of boot id ``boot``)."""
        hello = self.recv_until(HelloMsg)
        self.boot = self.boot if boot is None else boot
        unit_nonce = os.urandom(16)
        self.keys = protocol.derive_session(KEY, hello.nonce, unit_nonce, self.boot)
        self.sock.sendto(protocol.encode_welcome(HS, WelcomeMsg(hello.nonce, unit_nonce, self.boot, 0)), self.peer)

    def sensor(self, seq: int, t_us: int | None = None, lvdt=None, status: int = 0, ack: int = 0,
               trips: int = 0) -> bytes:
        if t_us is None:
            t_us = round((time.monotonic() - self.t0) * 1e6)
        lvdt = tuple(float(seq) * 0.01 + i for i in range(6)) if lvdt is None else lvdt
        return protocol.encode_sensor(self.keys.sensor, SensorMsg(seq, t_us, self.boot, ack, status, 0, trips,
                                                                  lvdt, (0.0, 0.0, 0.0)))

    def send(self, seq: int, t_us: int | None = None, lvdt=None, status: int = 0, ack: int = 0,
             trips: int = 0, raw: bytes | None = None) -> None:
        if raw is None:
            raw = self.sensor(seq, t_us, lvdt, status, ack, trips)
        self.sock.sendto(raw, self.peer)

    def close(self):
        self.sock.close()


@pytest.fixture
def unit():
    u = FakeIOUnit()
    yield u
    u.close()


@pytest.fixture
def driver_on(unit):
    drivers = []

    def make(**kw):
        kw.setdefault("timeout", 0.2)
        kw.setdefault("connect_timeout", 0.2)
        d = Driver_(unit.url, **kw)
        unit.accept()   # the driver opens a session at once
        drivers.append(d)
        return d

    yield make
    for d in drivers:
        d.close()


# ---------------------------------------------------------------------- the driver alone

def test_url_is_validated():
    """closed form: udp://HOST:PORT only."""
    assert parse_udp_url("udp://127.0.0.1:9900") == ("127.0.0.1", 9900)
    for bad in ["tcp://127.0.0.1:9900", "udp://127.0.0.1", "udp://:9900", "udp://h:0",
                "udp://h:70000", "udp://h:9900/path", "127.0.0.1:9900"]:
        with pytest.raises(ValueError, match="hardware URL"):
            parse_udp_url(bad)


def test_reads_frames_in_order_with_values(unit, driver_on):
    """closed form: the frames sent are read back, seq and volts intact, nothing lost."""
    d = driver_on()
    for seq in (1, 2, 3):
        unit.send(seq)
        f = d.read()
        assert f.valid and f.seq == seq and f.lost == 0 and not f.late
        np.testing.assert_allclose(f.lvdt_v, [seq * 0.01 + i for i in range(6)], rtol=1e-6)
        assert f.gyro_v.shape == (3,)
    s = d.stats()
    assert s["frames_returned"] == 3 and s["lost"] == 0 and s["rejected"] == 0


def test_a_dropped_frame_is_counted_as_lost(unit, driver_on):
    """closed form: seq 1, 2, 4 → the frame 4 reports one frame lost."""
    d = driver_on()
    got = []
    for seq in (1, 2, 4, 5):
        unit.send(seq)
        got.append(d.read())
    assert [f.lost for f in got] == [0, 0, 1, 0]
    assert d.stats()["lost"] == 1


def test_out_of_order_and_duplicate_frames_are_discarded(unit, driver_on):
    """closed form: after seq 3, a seq 2 (older) and a second seq 3 are discarded and counted;
    the read that only saw them times out."""
    d = driver_on(timeout=0.05)
    unit.send(1)
    assert d.read().seq == 1
    unit.send(3)
    assert d.read().lost == 1
    unit.send(2)
    unit.send(3)
    f = d.read()
    assert not f.valid
    s = d.stats()
    assert s["out_of_order"] == 1 and s["duplicates"] == 1 and s["timeouts"] == 1
    unit.send(4)
    f = d.read()
    assert f.valid and f.seq == 4 and f.lost == 0


def test_read_returns_the_newest_frame(unit, driver_on):
    """closed form: two frames queued before a read → the newer one, the older counted superseded."""
    d = driver_on()
    unit.send(1)
    unit.send(2)
    time.sleep(0.02)
    f = d.read()
    assert f.seq == 2 and f.lost == 0
    assert d.stats()["superseded"] == 1


def test_a_late_frame_is_flagged(unit, driver_on):
    """closed form: frames whose arrival lags their I/O-unit timestamp by 40 ms more than the
    others exceed late_after = 5 ms; frames sent at once after it are on time again."""
    d = driver_on(late_after=0.005)
    t = 1_000_000
    t_sent = time.monotonic()
    unit.send(1, t_us=t)
    assert not d.read().late
    time.sleep(0.041)
    unit.send(2, t_us=t + 1_000)        # sampled 1 ms after frame 1, arriving ≥ 41 ms after it
    f = d.read()
    assert f.valid and f.late and f.extra["delay_s"] > 0.03
    unit.send(3, t_us=t + round((time.monotonic() - t_sent) * 1e6))   # sampled as it is sent
    assert not d.read().late
    assert d.stats()["late"] == 1


def test_timeout_returns_an_invalid_frame_of_nans(unit, driver_on):
    """closed form: no frame within the timeout → valid=False, NaN values, counted."""
    d = driver_on(timeout=0.03)
    t = time.monotonic()
    f = d.read()
    elapsed = time.monotonic() - t
    assert not f.valid and f.extra["timeout"]
    assert np.all(np.isnan(f.lvdt_v)) and np.all(np.isnan(f.gyro_v))
    assert 0.025 <= elapsed < 1.0           # it waited, and it did return
    assert d.stats()["timeouts"] == 1
    # a read() with no write since the previous read sends a POLL first (keep-alive / poll)
    assert not d.read().valid
    assert isinstance(unit.recv_until(PollMsg), PollMsg)


def test_corrupt_datagrams_are_rejected_and_counted(unit, driver_on):
    """closed form: a bad MAC, a bad magic and a short datagram are counted by reason; the good
    frame behind them is read."""
    d = driver_on()
    good = unit.sensor(1, t_us=5, lvdt=(1.0,) * 6)
    unit.send(0, raw=good[:-1] + bytes([good[-1] ^ 0xFF]))
    unit.send(0, raw=b"XXXX" + good[4:])
    unit.send(0, raw=good[:6])
    unit.send(0, raw=good)
    time.sleep(0.02)
    f = d.read()
    assert f.valid and f.seq == 1
    s = d.stats()
    assert s["rejected"] == 3
    assert s["rejected_by_reason"] == {"mac": 1, "magic": 1, "short": 1}
    assert d.link_stats()["bad_mac"] == 1 and d.link_stats()["malformed"] == 2


def test_an_io_unit_restart_is_a_fault(unit, driver_on):
    """closed form: when the unit stops answering, the driver probes with a HELLO; a WELCOME with
    a new boot id (the unit restarted, its outputs and sequence reset) is a fault naming both ids,
    reported once; the new sequence then reads normally."""
    d = driver_on(timeout=0.03)
    unit.send(500)
    assert d.read().seq == 500
    f = d.read()                               # the unit is silent: a timeout, then a HELLO probe
    assert not f.valid and f.fault is None
    unit.accept(boot=2)
    unit.send(1)
    f = d.read()
    assert f.fault is not None and "restarted" in f.fault and "00000001 → 00000002" in f.fault
    unit.send(2)
    f = d.read()
    assert f.valid and f.seq == 2 and f.fault is None
    s = d.stats()
    assert s["resyncs"] == 1 and s["out_of_order"] == 0 and s["sessions"] == 2
    assert d.link_stats()["faults"] == {"unit_restart": 1}


def test_write_sends_enable_1_and_refuses_non_finite(unit, driver_on):
    """closed form: write(u) → COMMAND enable=1 with u; write(NaN) → ValueError and an enable=0
    zero COMMAND goes out instead; safe() sends enable=0 three times under one seq."""
    d = driver_on(u_max_v=10.0)
    unit.send(1)
    d.read()
    d.write(np.array([1.0, -2.0, 3.0, -4.0, 5.0, -6.0]))
    cmd = unit.recv_until(CommandMsg)
    assert cmd.enable and cmd.valves_v == (1.0, -2.0, 3.0, -4.0, 5.0, -6.0) and cmd.sensor_ack == 1
    for bad, match in [([0, 0, math.nan, 0, 0, 0], r"links \[3\] are not finite"),
                       ([0, 0, 0, 0, 0, math.inf], r"links \[6\] are not finite"),
                       ([0, 11.0, 0, 0, 0, 0], r"links \[2\] exceed"),
                       ([0.0] * 5, "shape")]:
        with pytest.raises(ValueError, match=match):
            d.write(np.array(bad))
        copies = [unit.recv_until(CommandMsg) for _ in range(3)]
        assert all(not c.enable and c.valves_v == (0.0,) * 6 for c in copies)
        assert len({c.seq for c in copies}) == 1 and copies[0].seq > cmd.seq
    d.close()
    copies = [unit.recv_until(CommandMsg) for _ in range(3)]
    assert all(not c.enable for c in copies)
    with pytest.raises(RuntimeError):
        d.read()


def test_nothing_listening_times_out_cleanly():
    """closed form: a URL where nothing listens → invalid frames, no exception."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    with Driver_(f"udp://127.0.0.1:{port}", timeout=0.02, connect_timeout=0.05) as d:
        assert not d.read().valid
        d.write(np.zeros(6))
        assert not d.read().valid


# ---------------------------------------------------------------------- with the emulator

@pytest.fixture
def emulator():
    emus = []

    def make(plant=None, **kw):
        kw.setdefault("port", 0)
        kw.setdefault("key", KEY)
        emu = Emulator(CFG, plant or FakePlant(), **kw).start()
        emus.append(emu)
        return emu

    yield make
    for e in emus:
        e.stop()


def test_driver_controls_the_emulated_platform(emulator):
    """closed form: with u = 2 V the test platform moves 0.5·2 = 1 cm/s, i.e. LVDT 0.2 V/s."""
    plant = FakePlant()
    emu = emulator(plant)
    with Driver_(emu.url, timeout=0.1) as d:
        frames = []
        for _ in range(30):
            f = d.read()
            if f.valid:
                frames.append(f)
            d.write(np.full(6, 2.0))
        assert len(frames) >= 25
        seqs = [f.seq for f in frames]
        assert seqs == sorted(seqs)
        assert frames[-1].lvdt_v[0] > frames[5].lvdt_v[0] > 0
        # the reading equals the plant's own state (float32 on the wire)
        assert frames[-1].extra["valves_enabled"]
        np.testing.assert_allclose(emu.valves, 2.0)
        assert emu.commands_received >= 29 and emu.commands_rejected == 0


def test_a_frame_dropped_by_the_emulator_is_lost_for_the_driver(emulator):
    """closed form: drop_sensor_frames(1) uses up one seq → the driver reports lost = 1."""
    emu = emulator()
    with Driver_(emu.url, timeout=0.1) as d:
        for _ in range(3):
            d.read()
            d.write(np.zeros(6))
        emu.drop_sensor_frames(1)
        lost = 0
        for _ in range(5):
            f = d.read()
            lost += f.lost
            d.write(np.zeros(6))
        assert lost == 1 and d.stats()["lost"] == 1


def test_watchdog_zeroes_the_valves_when_commands_stop(emulator):
    """The I/O unit zeroes its valves by itself when no valid command arrives for 50 ms,
    reports the trip in its status, and resumes with the next enable=1 command."""
    emu = emulator()
    with Driver_(emu.url, timeout=0.1) as d:
        for _ in range(5):
            d.read()
            d.write(np.full(6, 3.0))
        assert wait_for(lambda: emu.valves[0] == 3.0)
        t_stop = time.monotonic()
        assert wait_for(lambda: emu.valves[0] == 0.0, timeout=1.0)
        silence = time.monotonic() - t_stop
        assert 0.045 <= silence < 0.15, silence   # 50 ms nominal (~50-70 ms observed)
        assert emu.watchdog_trips == 1
        assert 0.05 <= emu.last_trip_after_s < 0.1, emu.last_trip_after_s   # the unit's own clock
        for _ in range(50):                         # a POLL does not feed the watchdog
            f = d.read()
            if f.valid and f.extra["watchdog_tripped"]:
                break
        assert f.extra["watchdog_tripped"] and not f.extra["valves_enabled"]
        assert f.fault is not None and "watchdog tripped" in f.fault   # it cut valves being driven
        assert f.extra["io_watchdog_trips"] == 1
        assert np.all(emu.valves == 0.0)
        d.write(np.full(6, 1.0))                    # resumes only with a new enable=1 command
        assert wait_for(lambda: emu.valves[0] == 1.0)
        assert not emu.status & Status.WATCHDOG_TRIPPED


def test_enable_0_zeroes_the_valves(emulator):
    """closed form: safe() (enable=0) zeroes the outputs at once, without a watchdog trip."""
    emu = emulator()
    with Driver_(emu.url, timeout=0.1) as d:
        d.read()
        d.write(np.full(6, 4.0))
        assert wait_for(lambda: emu.valves[0] == 4.0)
        d.safe()
        assert wait_for(lambda: not emu.status & Status.VALVES_ENABLED)
        assert np.all(emu.valves == 0.0)
        assert emu.watchdog_trips == 0
        # the three copies of the safe command share one seq: one applied, two ignored
        assert wait_for(lambda: emu.stats()["commands_stale"] == 2)


class RawController:
    """A bare socket with the key playing the controller: completes a handshake with the unit and
    sends hand-made COMMAND/POLL frames under the session's key."""

    def __init__(self, emu):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)
        self.unit = ("127.0.0.1", emu.port)
        self.keys = None

    def handshake(self) -> None:
        hello_nonce = os.urandom(16)
        self.sock.sendto(protocol.encode_hello(HS, hello_nonce), self.unit)
        while True:
            data = self.sock.recv(2048)
            if protocol.frame_type(data) is FrameType.WELCOME:
                w = protocol.decode(data, HS)
                if w.client_nonce == hello_nonce:
                    break
        self.keys = protocol.derive_session(KEY, hello_nonce, w.unit_nonce, w.boot_id)

    def command(self, seq: int, valves, enable: bool = True) -> None:
        self.sock.sendto(protocol.encode_command(self.keys.command, seq, 0, enable, valves), self.unit)

    def raw_command(self, seq: int, valves, enable: int = 1) -> None:
        """A COMMAND with an authentic MAC around any field values (the encoder would refuse them)."""
        import hashlib
        import hmac
        body = struct.pack("<QQB7x6f", seq, 0, enable, *valves)
        head = struct.pack("<4sBBH", b"STWP", 2, 2, len(body))
        self.sock.sendto(head + body + hmac.new(self.keys.command, head + body, hashlib.sha256).digest()[:16],
                         self.unit)

    def sensors(self, n: int = 200):
        for _ in range(n):
            data = self.sock.recv(2048)
            if protocol.frame_type(data) is FrameType.SENSOR:
                yield protocol.decode(data, self.keys.sensor)

    def close(self) -> None:
        self.sock.close()


def test_non_finite_and_out_of_range_commands_are_rejected(emulator):
    """closed form: an authentic COMMAND with NaN or |u| > 10 V is refused and counted; the
    valves keep the last valid command and then zero at the watchdog."""
    emu = emulator()
    ctl = RawController(emu)
    sock = ctl.sock
    try:
        ctl.handshake()
        ctl.command(1, [2.0] * 6)
        assert wait_for(lambda: emu.valves[0] == 2.0)
        ctl.raw_command(2, [math.nan, 0, 0, 0, 0, 0])
        ctl.raw_command(3, [0, 0, 0, 0, 0, 12.0])
        ctl.raw_command(4, [0, 0, 0, 0, 0, 0], enable=7)
        sock.sendto(b"garbage", ctl.unit)
        assert wait_for(lambda: emu.commands_rejected == 4)
        assert emu.stats()["rejected_by_reason"] == {"non_finite": 1, "range": 1, "field": 1, "short": 1}
        assert np.all(emu.valves == 2.0) or emu.watchdog_trips == 1
        assert wait_for(lambda: emu.watchdog_trips == 1, timeout=1.0)
        assert np.all(emu.valves == 0.0)
        # the SENSOR frames tell the controller that frames were rejected
        for msg in ctl.sensors():
            if msg.watchdog_trips == 1:
                break
        assert isinstance(msg, SensorMsg) and msg.rx_rejected == 4 and msg.watchdog_trips == 1
        assert msg.status & Status.WATCHDOG_TRIPPED and not msg.status & Status.VALVES_ENABLED
    finally:
        sock.close()


def test_stale_commands_are_ignored(emulator):
    """closed form: a COMMAND whose seq is not newer than the last applied one changes nothing."""
    emu = emulator()
    ctl = RawController(emu)
    try:
        ctl.handshake()
        ctl.command(10, [1.0] * 6)
        ctl.command(9, [5.0] * 6)
        ctl.command(10, [5.0] * 6)
        assert wait_for(lambda: emu.stats()["commands_stale"] == 2)
        assert np.all(emu.valves == 1.0)
        assert emu.link_stats()["replayed"] == 1      # #9 after #10 (#10 again: a duplicate)
        # a new session (a new handshake) starts its command sequence afresh
        ctl.handshake()
        ctl.command(1, [3.0] * 6)
        assert wait_for(lambda: emu.valves[0] == 3.0)
    finally:
        ctl.close()


def test_lockstep_matches_the_in_process_platform(emulator):
    """closed form: in lockstep each command advances exactly one period, so the readings over
    UDP equal (to float32) those of the same platform driven in-process, cycle by cycle."""
    emu = emulator(FakePlant(), lockstep=True)
    reference = FakePlant()
    rng = np.random.default_rng(3)
    commands = rng.uniform(-5, 5, size=(200, 6))
    with Driver_(emu.url, timeout=1.0) as d:
        for u in commands:
            f = d.read()
            ref = reference.read()
            assert f.valid and f.lost == 0 and not f.late
            np.testing.assert_allclose(f.lvdt_v, ref.lvdt_v, atol=2e-6)
            d.write(u)
            reference.write(u)
        f = d.read()                         # the answer to the last command
        ref = reference.read()
        np.testing.assert_allclose(f.lvdt_v, ref.lvdt_v, atol=2e-6)
        assert f.timestamp == pytest.approx(reference.t, abs=1e-6)   # simulated time
        assert f.extra["status"] & Status.LOCKSTEP
        # a read without a write sends a POLL: the same sample again, no advance
        steps = emu.stats()["steps"]
        assert steps == 1 + len(commands)
        a = d.read()
        b = d.read()
        assert (a.seq, b.seq) == (f.seq + 1, f.seq + 2)
        assert np.array_equal(a.lvdt_v, f.lvdt_v) and np.array_equal(b.lvdt_v, f.lvdt_v)
        assert emu.stats()["steps"] == steps
        assert d.stats()["timeouts"] == 0


def test_a_failing_platform_zeroes_the_valves_and_stops_the_frames(emulator):
    """closed form: when the simulated platform raises, the unit zeroes its valves and stops
    sending: the controller's reads time out (and its loop halts on lost frames)."""
    emu = emulator(FakePlant(fail_after=5))
    with Driver_(emu.url, timeout=0.05) as d:
        valid = 0
        for _ in range(15):
            valid += d.read().valid
            d.write(np.full(6, 1.0))
        assert emu.fault is not None and "link 3" in emu.fault
        assert np.all(emu.valves == 0.0)
        assert not d.read().valid and valid <= 5


@pytest.mark.parametrize("plant", ["ideal", "realistic"])
def test_lockstep_over_udp_equals_the_in_process_simulator(emulator, plant):
    """closed form: the simulator behind a lockstep emulator, driven over UDP, samples exactly
    what the same simulator (same seed) samples in-process for the same (float32) valve inputs."""
    from control_core.hardware.sim.driver import SimulatorDriver

    emu = emulator(SimulatorDriver(CFG, plant=plant, seed=7), lockstep=True)
    local = SimulatorDriver(CFG, plant=plant, seed=7)
    t = np.arange(60) * 0.01
    commands = np.outer(np.sin(2 * np.pi * 2 * t), [1.0, -0.5, 0.8, 2.0, -1.5, 0.3]) + 0.5
    first = None
    with Driver_(emu.url, timeout=2.0) as d:
        for u in commands:
            f = d.read()
            ref = local.read()
            first = ref.lvdt_v.copy() if first is None else first
            assert f.valid and f.lost == 0
            np.testing.assert_array_equal(f.lvdt_v, np.float32(ref.lvdt_v))
            np.testing.assert_array_equal(f.gyro_v, np.float32(ref.gyro_v))
            assert f.timestamp == pytest.approx(ref.timestamp, abs=1e-6)
            d.write(u)
            local.write(np.float32(u).astype(float))   # what the wire carries
    assert np.max(np.abs(ref.lvdt_v - first)) > 0.05   # the platform did move (V; 0.2 V/cm)


@pytest.mark.slow
@pytest.mark.parametrize("number, plant", [(1, "ideal"), (2, "realistic")])
def test_a_run_through_the_emulator_equals_the_in_process_run(number, plant):
    """The same run (paper's Experiment 1 or 2, computed-force gain, unbalanced payload)
    through the lockstep emulator over UDP gives the in-process result, to float32 rounding."""
    from control_core.hardware.sim.driver import SimulatorDriver
    from control_core.model.kinematics import Geometry
    from control_core.runtime.loop import ControlLoop, RunSpec
    from control_core.model.statics import unbalanced_payload
    from control_core.planning.trajectory import preset

    payload = unbalanced_payload(Geometry.from_config(CFG))
    traj = preset(f"experiment{number}")
    q0 = traj.pose_at(0.0)

    def run(driver):
        records = []
        loop = ControlLoop(CFG, driver, payload, record_sink=records.append)
        loop.step()
        loop.start_run(RunSpec(run_id="r", trajectory=traj, controller="computed_force"))
        for _ in range(3000):
            loop.step()
            if loop.state in ("done", "halted"):
                break
        return loop, np.array([r.xi for r in records])

    local, xi_local = run(SimulatorDriver(CFG, plant=plant, payload=payload, initial_pose=q0, seed=5))
    emu = Emulator(CFG, SimulatorDriver(CFG, plant=plant, payload=payload, initial_pose=q0, seed=5),
                   port=0, lockstep=True, key=KEY).start()
    try:
        with UdpHardwareDriver.from_config(CFG, emu.url, timeout=2.0, key=KEY) as d:
            remote, xi_remote = run(d)
            stats = d.stats()
    finally:
        emu.stop()
    assert local.state == remote.state == "done", (local.halt_reason, remote.halt_reason)
    assert xi_local.shape == xi_remote.shape
    assert np.max(np.abs(xi_local - xi_remote)) < 1e-4          # cm
    assert stats["lost"] == 0 and stats["timeouts"] == 0 and stats["rejected"] == 0
    spread = remote.run_metrics("r")["spread_max_cm"]
    assert spread == pytest.approx(local.run_metrics("r")["spread_max_cm"], abs=1e-4)
    if plant == "ideal":
        assert spread < 0.01    # computed-force gain on the ideal plant
