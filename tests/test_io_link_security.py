"""The I/O link under attack and under unit faults, on loopback (docs/PROTOCOL.md, "What the key
protects"): captured COMMANDs replayed from another socket and from the bound address, forged
and replayed HELLOs, a second controller trying to take over, an impostor on the unit's port
after the unit died; and the unit's own alarms: its watchdog, a restart (boot id change), a
wrong acknowledgement, disabled valves. Nothing may move; each refusal is counted; each fault
halts the loop with its reason, valves zero."""
from __future__ import annotations

import os
import socket
import threading
import time

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.udp import protocol
from control_core.hardware.udp.emulator import Emulator
from control_core.hardware.udp.protocol import FrameType, SensorMsg, WelcomeMsg
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.hardware.udp import UdpHardwareDriver
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.model.statics import Payload
from control_core.planning.trajectory import preset

from support.wait import wait_until
from support.linkproxy import LinkProxy  # the loopback wire tap and impairment

KEY = b"shared key of the test I/O link"
WRONG_KEY = b"a guess at the key of the I/O link"
BASE = load_config()
CFG = BASE.model_copy(update={"control": BASE.control.model_copy(update={"initial_test_s": 0.2, "homing_min_s": 0.3})})
TRAJ = preset("experiment1")
# How late a frame may be before it is missing: 250 ms here, not the product's one period, since
# a loaded test machine can starve the in-process unit's thread for tens of ms; these tests are
# about the link's faults, not about the machine's load.
SLACK = 0.25


def realtime() -> bool:
    """SCHED_FIFO 10 for the calling thread when permitted: the unit's and the tap's threads ask
    for it, as `stewart-console emulator` does, so that a loaded test machine does not starve
    them (which would be a right halt on lost frames, before the case under test)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return True
    except (AttributeError, OSError):
        return False


def plant() -> SimulatorDriver:
    return SimulatorDriver(CFG, plant="ideal", payload=Payload(), initial_pose=TRAJ.pose_at(0.0))


def z_of(emu: Emulator) -> float:
    return float(emu.driver.truth()["pose"][2])


def wait_for(predicate, timeout: float = 2.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


class HaltedConsole:
    """A console in the halted state: every cycle it reads and sends enable=0 (as ControlLoop does
    while latched), in a thread, until stopped."""

    def __init__(self, driver: UdpHardwareDriver):
        self.driver = driver
        self.stop = threading.Event()
        self.timeouts = 0
        self.reads = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            f = self.driver.read()
            self.timeouts += not f.valid
            self.reads += 1
            self.driver.safe()

    def join(self) -> None:
        self.stop.set()
        self.thread.join(5)


@pytest.fixture
def rig():
    """An emulated unit (free-running, ideal plant at z = 65 cm) behind a wire tap."""
    made = []

    def make(**emu_kw):
        emu_kw.setdefault("port", 0)
        emu_kw.setdefault("watchdog_s", 0.3)   # a loaded machine may stall the test's console thread
        emu = Emulator(CFG, plant(), key=KEY, thread_init=realtime, **emu_kw).start()
        tap = LinkProxy(emu.port, thread_init=realtime)
        drv = UdpHardwareDriver.from_config(CFG, tap.url, timeout=SLACK, key=KEY)
        made.append((emu, tap, drv))
        return emu, tap, drv

    yield make
    for emu, tap, drv in made:
        drv.close()
        tap.stop()
        emu.stop()


def test_captured_commands_replayed_from_another_socket_or_the_bound_address_move_nothing(rig):
    """The console drove 3 V (captured on the wire), then halted (enable=0 every cycle). Those
    3 V COMMANDs resent for 2 s from another local port (foreign) and from the console's own
    address (replayed: their sequence numbers are old) leave the valves at zero and the platform
    where it is; every one is counted."""
    emu, tap, drv = rig()
    for _ in range(30):
        drv.read()
        drv.write(np.full(6, 3.0))
    assert wait_for(lambda: emu.valves[0] == 3.0)
    console = HaltedConsole(drv)
    try:
        assert wait_for(lambda: np.all(emu.valves == 0.0))
        captured = tap.captured_of("up", FrameType.COMMAND)[:30]
        assert len(captured) == 30
        time.sleep(0.05)
        z_halted = z_of(emu)
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        attacker.bind(("127.0.0.1", 0))
        unit = ("127.0.0.1", emu.port)
        worst = 0.0
        try:
            for i in range(200):                       # 2 s at 100 Hz
                cmd = captured[i % len(captured)]
                attacker.sendto(cmd, unit)             # foreign source
                tap.back.sendto(cmd, unit)             # the bound controller's address, old seq
                worst = max(worst, float(np.max(np.abs(emu.valves))))
                time.sleep(0.01)
        finally:
            attacker.close()
        wait_until(lambda: (ls := emu.link_stats())["foreign"] >= 200 and ls["replayed"] >= 200, timeout=5,
                   what="every foreign and replayed datagram taken by the unit", detail=emu.link_stats)
        worst = max(worst, float(np.max(np.abs(emu.valves))))
    finally:
        console.join()
    assert worst == 0.0
    assert abs(z_of(emu) - z_halted) < 1e-9          # the platform did not rise
    ls = emu.link_stats()
    assert ls["foreign"] >= 200 and ls["replayed"] >= 200, ls
    # the console's own link kept working (a loaded test machine delays some frames)
    assert console.timeouts < 0.25 * console.reads, (console.timeouts, console.reads)


def test_one_captured_command_replayed_200_times_is_applied_never(rig):
    """A single captured 3 V COMMAND replayed 200 times, from the bound address, while the console
    is halted: applied 0 times, 200 counted as replayed."""
    emu, tap, drv = rig()
    drv.read()
    drv.write(np.full(6, 3.0))
    assert wait_for(lambda: emu.valves[0] == 3.0)
    console = HaltedConsole(drv)
    try:
        assert wait_for(lambda: np.all(emu.valves == 0.0))
        cmd = tap.captured_of("up", FrameType.COMMAND)[0]   # the 3 V one
        before = emu.link_stats()["replayed"]
        for _ in range(200):
            tap.back.sendto(cmd, ("127.0.0.1", emu.port))
            assert np.all(emu.valves == 0.0)
            time.sleep(0.001)   # paced below what the socket buffers hold: none lost in the kernel
        assert wait_for(lambda: emu.link_stats()["replayed"] - before >= 200), emu.link_stats()
    finally:
        console.join()
    assert np.all(emu.valves == 0.0)


def test_forged_and_replayed_hellos_divert_nothing(rig):
    """A flood of HELLOs without the key and of a captured (authentic) HELLO, from another port,
    while the console reads: no WELCOME and no SENSOR frame goes to the flooder, the console's
    stream goes on, each HELLO is counted (forged or replayed)."""
    emu, tap, drv = rig()
    drv.read()
    captured_hello = tap.captured_of("up", FrameType.HELLO)[0]
    console = HaltedConsole(drv)
    flooder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flooder.bind(("127.0.0.1", 0))
    flooder.setblocking(False)
    wrong = protocol.handshake_key(WRONG_KEY)
    received = []
    try:
        peer_before = emu.peer
        for i in range(300):
            flooder.sendto(protocol.encode_hello(wrong, os.urandom(16)), ("127.0.0.1", emu.port))
            flooder.sendto(captured_hello, ("127.0.0.1", emu.port))
            time.sleep(0.002)   # paced below what the socket buffers hold: none lost in the kernel
            if i % 10 == 0:
                assert emu.peer == peer_before
        assert wait_for(lambda: emu.link_stats()["forged_hello"] == 300), emu.link_stats()
        assert wait_for(lambda: emu.link_stats()["replayed"] >= 300), emu.link_stats()
        time.sleep(0.05)
        while True:
            try:
                received.append(flooder.recv(2048))
            except BlockingIOError:
                break
    finally:
        flooder.close()
        console.join()
    assert received == []
    assert emu.peer == tap.controller_address
    assert console.timeouts < 0.25 * console.reads, (console.timeouts, console.reads)


def test_a_second_controller_with_the_key_cannot_take_over_a_driven_unit(rig):
    """Binding: while the first console drives, a second one (even with the key) is refused and
    counted as foreign; once the first has gone silent (the unit's watchdog tripped), the second
    may take the unit."""
    emu, tap, first = rig()
    stop = threading.Event()

    def drive():
        while not stop.is_set():
            first.read()
            first.write(np.full(6, 2.0))

    th = threading.Thread(target=drive, daemon=True)
    th.start()
    second = UdpHardwareDriver.from_config(CFG, emu.url, timeout=0.02, connect_timeout=0.1, key=KEY)
    try:
        assert wait_for(lambda: emu.valves[0] == 2.0)
        foreign_before = emu.link_stats()["foreign"]
        for _ in range(10):
            assert not second.read().valid
            second.write(np.full(6, 5.0))
            assert np.all(emu.valves <= 2.0)
        assert emu.link_stats()["foreign"] > foreign_before
        assert emu.peer == tap.controller_address
        stop.set()
        th.join(5)
        assert wait_for(lambda: emu.watchdog_trips >= 1)
        for _ in range(30):
            if second.read().valid:
                break
            second.write(np.zeros(6))
        second.write(np.full(6, 1.0))
        assert wait_for(lambda: emu.valves[0] == 1.0)
        assert emu.peer[1] == second._sock.getsockname()[1]
    finally:
        stop.set()
        second.close()


def test_an_impostor_on_the_units_port_after_it_died_is_never_trusted():
    """The unit dies; a process without the key binds its port and answers the console with
    everything it captured on the wire (WELCOMEs, SENSOR frames) and with forged ones. The
    console returns no frame from it, halts on lost frames, and halts again after a reset."""
    emu = Emulator(CFG, plant(), key=KEY, port=0, thread_init=realtime).start()
    tap = LinkProxy(emu.port, thread_init=realtime)
    drv = UdpHardwareDriver.from_config(CFG, tap.url, timeout=SLACK, key=KEY)
    loop = ControlLoop(CFG, drv, Payload())
    stop = threading.Event()
    try:
        for _ in range(20):
            loop.step()
        assert loop.state == "idle", loop.halt_reason
        captured = tap.captured_of("down", FrameType.WELCOME) + tap.captured_of("down", FrameType.SENSOR)
        port = tap.port
        emu.stop()
        tap.stop()
        time.sleep(0.05)
        drv.read()                  # takes what the real unit sent before it died
        received_alive = drv.stats()["frames_received"]
        impostor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        impostor.bind(("127.0.0.1", port))
        impostor.settimeout(0.05)
        wrong_hs = protocol.handshake_key(WRONG_KEY)
        wrong = protocol.derive_session(WRONG_KEY, b"c" * 16, b"u" * 16, 1)

        def impersonate():
            seq = 10_000
            while not stop.is_set():
                try:
                    data, addr = impostor.recvfrom(2048)
                except (socket.timeout, OSError):
                    continue
                for frame in captured:
                    impostor.sendto(frame, addr)
                if data[5] == FrameType.HELLO:          # echo its nonce in a WELCOME it cannot sign
                    impostor.sendto(protocol.encode_welcome(wrong_hs, WelcomeMsg(
                        bytes(data[8:24]), os.urandom(16), 1, 0)), addr)
                seq += 1
                impostor.sendto(protocol.encode_sensor(wrong.sensor, SensorMsg(
                    seq, seq * 10_000, 1, 0, 0, 0, 0, (1.0,) * 6, (0.0,) * 3)), addr)

        th = threading.Thread(target=impersonate, daemon=True)
        th.start()
        for _ in range(20):
            loop.step()
        assert loop.state == "halted" and "lost I/O frames" in loop.halt_reason
        loop.reset()
        for _ in range(20):
            loop.step()
        assert loop.state == "halted"
        stop.set()
        th.join(5)
        impostor.close()
        assert drv.stats()["frames_received"] == received_alive
        ls = drv.link_stats()
        assert ls["bad_mac"] > 0 and ls["replayed"] > 0, ls
    finally:
        stop.set()
        drv.close()


# ---------------------------------------------------------------------- the unit's own alarms

def running(emu: Emulator, drv: UdpHardwareDriver, cycles_in: int = 20, cfg=CFG) -> ControlLoop:
    """A ControlLoop on the driver, `cycles_in` cycles into the running phase of Experiment 1."""
    loop = ControlLoop(cfg, drv, Payload())
    for _ in range(5):
        loop.step()
    loop.start_run(RunSpec("hw", TRAJ, "constant"))
    for _ in range(400):
        loop.step()
        if loop.state == "running":
            break
    for _ in range(cycles_in):
        loop.step()
    assert loop.state == "running", loop.halt_reason
    assert np.any(emu.valves != 0.0)
    return loop


def steps_to_halt(loop: ControlLoop, limit: int) -> int:
    for n in range(1, limit + 1):
        loop.step()
        if loop.state == "halted":
            return n
    return limit + 1


@pytest.fixture
def unit():
    made = []

    def make(**emu_kw):
        # The watchdog at 300 ms (not 50): a loaded test machine may stall a normal-priority
        # loop thread for 100 ms and more, which would be a (right) halt before the fault under test.
        emu_kw.setdefault("watchdog_s", 0.3)
        emu = Emulator(CFG, plant(), key=KEY, port=0, thread_init=realtime, **emu_kw).start()
        drv = UdpHardwareDriver.from_config(CFG, emu.url, timeout=SLACK, key=KEY)
        made.append((emu, drv))
        return emu, drv

    yield make
    for emu, drv in made:
        drv.close()
        emu.stop()


def test_the_units_watchdog_trip_while_driving_halts(unit):
    """A stall of the console mid-run (twice the unit's watchdog time): the unit's watchdog zeroes
    the valves; the next cycle reads WATCHDOG_TRIPPED and halts with that reason (it does not
    drive the valves again)."""
    emu, drv = unit()
    loop = running(emu, drv)
    time.sleep(2 * emu.watchdog_s)
    assert np.all(emu.valves == 0.0) and emu.watchdog_trips == 1
    assert steps_to_halt(loop, 2) == 1
    assert "watchdog tripped" in loop.halt_reason
    assert wait_for(lambda: np.all(emu.valves == 0.0)) and not emu.status & protocol.VALVES_ENABLED
    assert drv.link_stats()["faults"] == {"watchdog": 1}


def test_a_unit_restart_mid_run_halts(unit):
    """The unit restarts (new boot id): within a few cycles the loop halts naming the restart."""
    emu, drv = unit()
    # More missing frames allowed than the default 3: on a loaded test machine the restarted
    # unit's answer may come after three frame times, and this test is about the restart.
    patient = CFG.model_copy(update={"safety": CFG.safety.model_copy(update={"lost_frames_s": 0.2})})
    loop = running(emu, drv, cfg=patient)
    old = emu.boot_id
    emu.restart()
    assert wait_for(lambda: emu.boot_id != old)
    assert steps_to_halt(loop, 20) <= 20
    assert "I/O unit restarted" in loop.halt_reason and f"{old:08x}" in loop.halt_reason
    for _ in range(5):
        loop.step()
    assert np.all(emu.valves == 0.0)


def test_a_wrong_acknowledgement_halts(unit):
    """The unit acknowledges a command this console never sent: the next cycle halts."""
    emu, drv = unit()
    loop = running(emu, drv)
    emu.corrupt_ack(1000)
    assert steps_to_halt(loop, 3) <= 2
    assert "did not send" in loop.halt_reason
    assert wait_for(lambda: np.all(emu.valves == 0.0))


def test_commands_that_are_not_applied_halt_within_the_stated_cycles():
    """Every COMMAND lost on the way (the frames still come): at most max_unacked_commands (3)
    may be pending; the loop halts when the 4th is, before the unit's own watchdog would cut."""
    emu = Emulator(CFG, plant(), key=KEY, port=0, watchdog_s=0.3, thread_init=realtime).start()
    tap = LinkProxy(emu.port, thread_init=realtime)
    drv = UdpHardwareDriver.from_config(CFG, tap.url, timeout=SLACK, key=KEY)
    try:
        loop = running(emu, drv)
        tap.drop = lambda direction, data: direction == "up" and data[5] == FrameType.COMMAND
        n = steps_to_halt(loop, 10)
        assert n <= CFG.hardware.udp.max_unacked_commands + 2, (n, loop.halt_reason)
        assert "has not applied the last 4 commands" in loop.halt_reason
        tap.drop = None
        for _ in range(3):
            loop.step()
        assert wait_for(lambda: np.all(emu.valves == 0.0))
    finally:
        drv.close()
        tap.stop()
        emu.stop()


def test_valves_disabled_at_the_unit_while_driving_halts(unit):
    """The unit's valve enable line goes off (its interlock) mid-run: the loop halts at once."""
    emu, drv = unit()
    loop = running(emu, drv)
    emu.disable_valves()
    assert steps_to_halt(loop, 3) <= 2
    assert "valves disabled" in loop.halt_reason
    assert np.all(emu.valves == 0.0)
