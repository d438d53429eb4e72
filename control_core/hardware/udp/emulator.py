"""A stand-in for the platform's I/O unit: the protocol of ``docs/PROTOCOL.md`` served on a UDP
socket, with a simulated platform behind it.

``Emulator(cfg, driver)`` wraps any in-process :class:`~control_core.hardware.interface.Driver` whose
``read()`` advances the platform by one period and samples it (the SimulatorDriver, or a test
double), and behaves like the I/O unit:

- authenticated: it answers only HELLOs whose MAC verifies with the shared key, takes COMMAND
  and POLL frames only under the session keys of a completed handshake, and only from the
  session's address; once armed it stays bound to that controller until its watchdog trips.
  Refused datagrams are counted by kind (:meth:`Emulator.link_stats`) and logged (throttled).
- free-running (default): samples every 1/rate_hz s on absolute deadlines and sends a SENSOR
  frame to its controller; applies each valid new COMMAND as it arrives; zeroes its valve outputs by
  itself when no valid new COMMAND has arrived for ``watchdog_s`` (50 ms).
- lockstep (``lockstep=True``): advances the plant one period per new COMMAND, then sends the
  SENSOR frame; a HELLO is answered with the latest sample without advancing. Deterministic and
  as fast as the controller, over the real socket.

Everything (socket, plant, watchdog) runs in one thread; the counters and ``valves`` may be read
from any thread. The unit's sessions (HELLOs, pending handshakes, binding, freshness) are
``udp/unit_session.py``, its counters ``udp/unit_counters.py``, the plant stepping and watchdog
``unit_platform.py``; this module keeps the socket loop and fault injection.
"""
from __future__ import annotations

import logging
import math
import os
import select
import socket
import threading
import time
from typing import Callable

from . import protocol
from ..interface import Driver
from .protocol import CommandMsg, FrameType, LinkEvents, PollMsg, ProtocolError, SensorMsg, Status
from .unit_counters import UnitCounters
from .unit_session import UnitSession, UnitSessions
from ..sim.unit_platform import StandIn, TickSchedule, UnitPlatform

log = logging.getLogger(__name__)

__all__ = ["Emulator", "DEFAULT_PORT"]

DEFAULT_PORT = 9900


class Emulator(UnitSessions, StandIn):
    """The I/O unit: UDP server of the protocol with ``driver`` as the platform behind it.

    Parameters
    ----------
    cfg : Config; ``cfg.actuator.u_max_v`` is the valve output range (V) and
        ``cfg.control.rate_hz`` the default sampling rate.
    driver : in-process Driver; ``read()`` must advance the platform by 1/rate_hz s.
    key : the shared key of the link (bytes, at least 16).
    host, port : where to listen (port 0: an ephemeral port, see :attr:`port`).
    rate_hz : Hz, sampling rate (default cfg.control.rate_hz).
    lockstep : advance one period per COMMAND instead of in real time.
    watchdog_s : s, valves zeroed when no valid new COMMAND arrives for this long.
    peer_timeout_s : s, the session ends (SENSOR frames stop) when nothing valid came from its
        controller for this long.
    thread_init : called first in the I/O unit's thread (e.g. to ask for real-time priority);
        its return value is kept in :attr:`thread_init_result`.
    """

    def __init__(self, cfg, driver: Driver, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 rate_hz: float | None = None, lockstep: bool = False, watchdog_s: float = 0.05,
                 peer_timeout_s: float = 1.0, *, key: bytes, thread_init: Callable[[], object] | None = None):
        rate = cfg.control.rate_hz if rate_hz is None else float(rate_hz)
        if not (math.isfinite(rate) and 0 < rate <= 5000):
            raise ValueError(f"rate_hz = {rate_hz!r} Hz must be in (0, 5000]")
        self.platform = UnitPlatform(driver, watchdog_s)
        if not (math.isfinite(peer_timeout_s) and peer_timeout_s > 0):
            raise ValueError(f"peer_timeout_s = {peer_timeout_s!r} s must be a finite number > 0")
        try:
            self._key = protocol.check_key(key)
        except ProtocolError as exc:
            raise ValueError(str(exc)) from None
        self._hs_key = protocol.handshake_key(self._key)
        self.cfg = cfg
        self.driver = driver
        self.host = host
        self.rate_hz = rate
        self.period = 1.0 / rate
        self.lockstep = bool(lockstep)
        self.watchdog_s = self.platform.watchdog_s
        self.peer_timeout_s = float(peer_timeout_s)
        self.u_max_v = float(cfg.actuator.u_max_v)
        self._requested_port = int(port)
        self._thread_init = thread_init
        self.thread_init_result: object = None
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._started = threading.Event()
        self._stop = threading.Event()
        self._tally = UnitCounters()
        self._lock = self._tally.lock   # guards the counters and fault injection
        self._events = LinkEvents(log, "I/O link (unit)")
        self._t0 = 0.0
        self._init_link_state()
        self._counters = self._tally.counts
        self._count = self._tally.count

    def _init_link_state(self) -> None:
        """A unit just booted: no session, no handshake pending, no fault injected."""
        self.boot_id = int.from_bytes(os.urandom(4), "little")
        self._init_sessions()
        self._peer_seen = 0.0
        self._seq = 0
        self._rejected_since_sensor = False
        self._drop_next = 0
        self._restart_requested = False
        self._interlock = False         # fault injection: the unit's valve enable line is off
        self._ack_offset = 0            # fault injection: acknowledge a wrong command
        self._boot_trips = 0            # watchdog trips since boot (sent in SENSOR frames)
        self._boot_rejected = 0         # datagrams rejected since boot (sent in SENSOR frames)

    # ------------------------------------------------------------------ public
    def start(self) -> "Emulator":
        """Bind the socket and start the I/O unit's thread; returns self once the thread runs."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.bind((self.host, self._requested_port))
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        self._sock = sock
        self._t0 = time.monotonic()
        self.platform.last_command = self._t0
        self._peer_seen = self._t0
        self.driver.write(self.platform.valves)
        if self.lockstep:
            self._advance()   # the first sample, as the controller's first read() of the simulator
        self._thread = threading.Thread(target=self._run, name="io-unit-emulator", daemon=True)
        self._thread.start()
        self._started.wait(5.0)
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread, zero the valves, make the plant driver safe and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        try:
            self.platform.make_safe()
        finally:
            if self._sock is not None:
                self._sock.close()

    @property
    def port(self) -> int:
        """The UDP port actually bound (useful with port=0)."""
        if self._sock is None:
            raise RuntimeError("emulator not started")
        return self._sock.getsockname()[1]

    @property
    def url(self) -> str:
        return f"udp://{self.host}:{self.port}"

    @property
    def peer(self):
        """(host, port) of the controller of the current session, or None."""
        s = self._session
        return None if s is None else s.addr

    @property
    def status(self) -> int:
        """The :class:`~control_core.hardware.udp.protocol.Status` flags as they would be sent now."""
        pf = self.platform
        return ((protocol.WATCHDOG_TRIPPED if pf.tripped else 0)
                | (protocol.VALVES_ENABLED if pf.enabled else 0)
                | (protocol.ARMED if pf.armed else 0)
                | (protocol.LOCKSTEP if self.lockstep else 0)
                | (protocol.COMMAND_REJECTED if self._rejected_since_sensor else 0))

    def stats(self) -> dict:
        """Counters since start, plus the rejection reasons and the current state."""
        out = self._tally.snapshot()
        out["status"] = [f.name for f in Status if self.status & f]
        out["valves_v"] = self.valves.tolist()
        peer = self.peer
        out["peer"] = None if peer is None else f"{peer[0]}:{peer[1]}"
        out["boot_id"] = self.boot_id
        out["fault"] = self.fault
        out["last_trip_after_s"] = self.last_trip_after_s
        return out

    def link_stats(self) -> dict:
        """The unit's security counters: datagrams refused by kind (``bad_mac``,
        ``forged_hello`` (a HELLO whose MAC does not verify), ``foreign`` (from an address that
        is not the bound controller's, or a takeover while it drives), ``replayed`` (authentic but
        not fresh: an old COMMAND/POLL seq or a HELLO nonce seen before), ``no_session``,
        ``malformed``, ``range``), ``duplicates`` (copies of the last accepted command),
        ``sessions`` and ``watchdog_trips``."""
        return self._tally.link_stats()

    @property
    def commands_received(self) -> int:
        return self._counters["commands_received"]

    @property
    def commands_rejected(self) -> int:
        return self._counters["commands_rejected"]

    @property
    def watchdog_trips(self) -> int:
        return self._counters["watchdog_trips"]

    # ------------------------------------------------------------------ fault injection
    def drop_sensor_frames(self, n: int = 1) -> None:
        """Fault injection: the next n SENSOR frames are not sent (their seq is used up), as if
        lost on the wire. For testing the controller's loss detection."""
        with self._lock:
            self._drop_next += int(n)

    def restart(self) -> None:
        """Fault injection: the unit restarts at once, as after a reset of its processor: a new
        boot id, the session forgotten, valves zero, the watchdog disarmed, seq from 1 again."""
        self._restart_requested = True

    def disable_valves(self, disabled: bool = True) -> None:
        """Fault injection: the unit's valve enable line is off (an interlock of the unit):
        commands are acknowledged but the outputs stay zero and VALVES_ENABLED is clear."""
        self._interlock = bool(disabled)
        if disabled:
            self.platform.zero_valves()

    def corrupt_ack(self, offset: int) -> None:
        """Fault injection: SENSOR frames acknowledge the command ``offset`` after the one applied
        (a unit confusing its commands); 0 restores the truth."""
        self._ack_offset = int(offset)

    # ------------------------------------------------------------------ the I/O unit
    def _reject(self, reason: str, why: str) -> None:
        self._tally.reject(reason)
        self._boot_rejected += 1
        self._rejected_since_sensor = True
        kind = {"mac": "bad_mac", "forged_hello": "forged_hello", "foreign": "foreign",
                "replay": "replayed", "no_session": "no_session", "range": "range"}.get(reason, "malformed")
        self._events.note(kind, why)

    def _send(self, data: bytes, addr) -> bool:
        try:
            self._sock.sendto(data, addr)
            return True
        except OSError:
            self._count("send_errors")
            return False

    def _handle(self, data, addr, now: float) -> bool:
        """One datagram. Returns True when lockstep must advance (a new COMMAND)."""
        try:
            kind = protocol.frame_type(data)
        except ProtocolError as exc:
            self._reject(exc.reason, f"malformed datagram from {addr[0]}:{addr[1]}: {exc}")
            return False
        if kind is FrameType.HELLO:
            self._hello(data, addr, now)
            return False
        if kind not in (FrameType.COMMAND, FrameType.POLL):
            self._reject("type", f"{kind.name} frame from {addr[0]}:{addr[1]}: the unit takes HELLO, POLL, COMMAND")
            return False
        sess = self._authenticate(data, addr, kind)
        if sess is None:
            return False
        msg = self._decode(data, kind)
        if msg is None or not self._take_session(sess, addr) or not self._fresh(msg, sess, kind):
            return False
        self._peer_seen = now
        if isinstance(msg, PollMsg):
            self._count("polls")
            if self.lockstep and self.platform.sample is not None:
                self._send_sensor()
            return False
        return self._apply_command(msg, sess, now)

    def _decode(self, data, kind: FrameType) -> CommandMsg | PollMsg | None:
        """The fields of an authentic COMMAND/POLL; None (counted) when malformed or, for a
        COMMAND, a valve voltage beyond ±u_max_v."""
        try:
            msg = protocol.decode_fields(data, kind)
        except ProtocolError as exc:
            self._reject(exc.reason, f"{kind.name} refused: {exc}")
            return None
        if isinstance(msg, CommandMsg):
            lim = self.u_max_v
            if not all(-lim <= v <= lim for v in msg.valves_v):
                self._reject("range", f"valve voltages {msg.valves_v} outside ±{lim} V")
                return None
        return msg

    def _apply_command(self, msg: CommandMsg, sess: UnitSession, now: float) -> bool:
        """A new valid COMMAND: acknowledged, the watchdog fed and cleared, the valves applied
        (zero when disabled, by the command or the interlock). True when applied."""
        sess.cmd_ack = msg.seq
        pf = self.platform
        pf.feed(now)
        pf.clear_trip()
        if pf.fault is not None:
            self._count("commands_refused_fault")
            return False
        if msg.enable and not self._interlock:
            pf.set_valves(msg.valves_v, True)
        else:
            pf.zero_valves()
        self._count("commands_received")
        return True

    def _check_watchdog(self, now: float) -> None:
        pf = self.platform
        if pf.watchdog_expired(now):
            pf.trip(time.monotonic())
            self._count("watchdog_trips")
            self._boot_trips += 1
            self._events.note("watchdog", f"watchdog: no valid command for {pf.last_trip_after_s * 1e3:.0f} ms, "
                                          "valves zeroed and WATCHDOG_TRIPPED set")

    def _do_restart(self) -> None:
        self._restart_requested = False
        self.boot_id = int.from_bytes(os.urandom(4), "little")
        self.platform.zero_valves()
        self.platform.disarm()
        self._session = None
        self._retired.clear()
        self._pending.clear()
        self._seq = 0
        self._boot_trips = self._boot_rejected = 0
        self._count("restarts")
        log.warning("I/O unit: restarted (boot id %08x)", self.boot_id)

    def _advance(self) -> None:
        """One period of the platform with the valves applied now, then a sample."""
        self.platform.advance()
        self._count("steps")

    def _send_sensor(self) -> None:
        sess = self._session
        pf = self.platform
        if pf.sample is None or sess is None:
            return
        self._seq += 1
        with self._lock:
            if self._drop_next > 0:
                self._drop_next -= 1
                self._counters["sensor_dropped"] += 1
                return
        t_us = (round(pf.steps * self.period * 1e6) if self.lockstep
                else round((time.monotonic() - self._t0) * 1e6))
        lvdt, gyro = pf.sample
        ack = sess.cmd_ack + self._ack_offset if sess.cmd_ack or self._ack_offset > 0 else 0
        try:
            data = protocol.encode_sensor(sess.keys.sensor, SensorMsg(
                self._seq, t_us, self.boot_id, max(0, ack), self.status,
                self._boot_rejected, self._boot_trips, tuple(lvdt.tolist()), tuple(gyro.tolist())))
        except ProtocolError as exc:
            pf.fail(f"the platform's sensors gave {exc}")
            return
        self._rejected_since_sensor = False
        if self._send(data, sess.addr):
            self._count("sensor_sent")

    def _drain(self, now: float) -> int:
        """Handle every queued datagram; returns how many were new COMMANDs."""
        n_new = 0
        while True:
            try:
                data, addr = self._sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return n_new
            except ConnectionRefusedError:
                continue   # an ICMP error for an earlier send: the datagram queue goes on
            except OSError:
                return n_new
            if self._handle(data, addr, now):
                n_new += 1
                if self.lockstep and self.platform.fault is None:
                    self._step_and_send()
            now = time.monotonic()

    def _step_and_send(self) -> None:
        if self.platform.step():   # a platform that refuses (a pose outside its range) is a fault
            self._count("steps")
            self._send_sensor()

    def _run(self) -> None:
        try:
            if self._thread_init is not None:
                try:
                    self.thread_init_result = self._thread_init()
                finally:
                    self._started.set()
            self._started.set()
            self._serve()
        except Exception as exc:  # never leave the valves driven by a dead I/O unit thread
            log.exception("emulator thread failed")
            self.platform.fault = f"emulator thread failed: {type(exc).__name__}: {exc}"
            try:
                self.platform.make_safe()
            except Exception:
                log.exception("driver.safe() failed")

    def _serve(self) -> None:
        poller = select.poll()
        poller.register(self._sock, select.POLLIN)
        ticks = TickSchedule(self.period, time.monotonic() + self.period)
        pf = self.platform
        while not self._stop.is_set():
            if self._restart_requested:
                self._do_restart()
            now = time.monotonic()
            self._end_silent_session(now)
            wake = now + 0.05
            deadline = pf.watchdog_deadline()
            if deadline is not None:
                wake = min(wake, deadline)
            if not self.lockstep:
                wake = min(wake, ticks.next_tick)
            if poller.poll(max(0.0, (wake - now) * 1000.0)):
                self._drain(time.monotonic())
            now = time.monotonic()
            self._check_watchdog(now)
            if not (self.lockstep or pf.fault is not None) and ticks.due(now):
                self._run_ticks(ticks, now)

    def _run_ticks(self, ticks: TickSchedule, now: float) -> None:
        """Free-running: every tick due by `now`, each a platform period and a SENSOR frame."""
        missed = ticks.catch_up(now)
        if missed:
            self._count("overruns", missed)
        while ticks.due(now) and not self._stop.is_set() and self.platform.fault is None:
            if ticks.late(now):
                self._count("overruns")
            # Commands are taken as they come, also between the frames of a catch-up burst,
            # so each frame acknowledges the newest command (as a unit on interrupts does).
            self._drain(time.monotonic())
            self._check_watchdog(time.monotonic())
            self._step_and_send()
            ticks.advance()
