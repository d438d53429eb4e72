"""A stand-in for the platform's I/O unit: the protocol of ``docs/PROTOCOL.md`` served on a UDP
socket, with a simulated platform behind it.

``Emulator(cfg, driver)`` wraps any in-process :class:`~control_core.drivers.base.Driver` whose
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
from any thread.
"""
from __future__ import annotations

import logging
import math
import os
import select
import socket
import threading
import time
from collections import OrderedDict, deque
from typing import Callable

from . import protocol
from .base import Driver
from .protocol import CommandMsg, FrameType, HelloMsg, LinkEvents, PollMsg, ProtocolError, SensorMsg, Status, WelcomeMsg
from .unit_platform import StandIn, TickSchedule, UnitPlatform

log = logging.getLogger(__name__)

__all__ = ["Emulator", "DEFAULT_PORT"]

DEFAULT_PORT = 9900
_PENDING_MAX = 8      # handshakes awaiting their first POLL/COMMAND, one per source address
_PENDING_TTL_S = 2.0  # a handshake not completed within this is forgotten
_RETIRED_KEPT = 8     # finished sessions whose frames are recognised (as replays) rather than as forgeries
_NONCES_KEPT = 4096   # HELLO nonces remembered (a HELLO with a nonce seen before is a replay)


#: The unit's counters (:meth:`Emulator.stats`), each with its meaning.
_UNIT_COUNTERS = {
    "commands_received": "valid new COMMAND frames applied",
    "commands_rejected": "datagrams refused (any reason), see rejected_by_reason",
    "commands_stale": "authentic COMMANDs not newer than the last accepted: ignored",
    "duplicates": "... of which copies of the last accepted one (safe() repeats)",
    "polls": "POLL frames answered",
    "hellos": "authentic HELLOs answered with a WELCOME",
    "sessions": "sessions started (a controller proved its handshake)",
    "watchdog_trips": "watchdog trips",
    "sensor_sent": "SENSOR frames sent",
    "sensor_dropped": "by fault injection (drop_sensor_frames)",
    "send_errors": "datagrams the socket did not take",
    "overruns": "free-running: periods the schedule fell behind",
    "steps": "plant periods advanced",
    "commands_refused_fault": "valid COMMANDs not applied: the platform failed",
    "restarts": "simulated unit restarts (restart())",
}


class _UnitSession:
    __slots__ = ("addr", "keys", "last_rx_seq", "cmd_ack", "created")

    def __init__(self, addr, keys: protocol.SessionKeys, created: float):
        self.addr = addr
        self.keys = keys
        self.last_rx_seq = 0   # newest COMMAND/POLL seq accepted
        self.cmd_ack = 0       # seq of the last COMMAND applied
        self.created = created


class Emulator(StandIn):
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
        self._lock = threading.Lock()   # guards the counters and fault injection
        self._events = LinkEvents(log, "I/O link (unit)")
        self._t0 = 0.0
        self._init_link_state()
        self._counters = dict.fromkeys(_UNIT_COUNTERS, 0)
        self._rejected_by_reason = {r: 0 for r in ProtocolError.REASONS + (
            "range", "foreign", "replay", "forged_hello", "no_session")}

    def _init_link_state(self) -> None:
        """A unit just booted: no session, no handshake pending, no fault injected."""
        self.boot_id = int.from_bytes(os.urandom(4), "little")
        self._session: _UnitSession | None = None
        self._pending: OrderedDict = OrderedDict()
        self._retired: deque = deque(maxlen=_RETIRED_KEPT)   # finished sessions, newest last
        self._nonces: deque = deque(maxlen=_NONCES_KEPT)
        self._nonce_set: set[bytes] = set()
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
        """The :class:`~control_core.drivers.protocol.Status` flags as they would be sent now."""
        pf = self.platform
        return ((protocol.WATCHDOG_TRIPPED if pf.tripped else 0)
                | (protocol.VALVES_ENABLED if pf.enabled else 0)
                | (protocol.ARMED if pf.armed else 0)
                | (protocol.LOCKSTEP if self.lockstep else 0)
                | (protocol.COMMAND_REJECTED if self._rejected_since_sensor else 0))

    def stats(self) -> dict:
        """Counters since start, plus the rejection reasons and the current state."""
        with self._lock:
            out = dict(self._counters)
            out["rejected_by_reason"] = {k: v for k, v in self._rejected_by_reason.items() if v}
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
        with self._lock:
            r = dict(self._rejected_by_reason)
            c = dict(self._counters)
        return {"bad_mac": r["mac"] + r["forged_hello"], "forged_hello": r["forged_hello"],
                "foreign": r["foreign"], "replayed": r["replay"], "no_session": r["no_session"],
                "range": r["range"],
                "malformed": sum(v for k, v in r.items()
                                 if k not in ("mac", "forged_hello", "foreign", "replay", "no_session", "range")),
                "duplicates": c["duplicates"], "sessions": c["sessions"],
                "watchdog_trips": c["watchdog_trips"]}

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
    def _count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._counters[key] += n

    def _reject(self, reason: str, why: str) -> None:
        with self._lock:
            self._counters["commands_rejected"] += 1
            self._rejected_by_reason[reason] += 1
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

    def _bound_and_driven(self) -> bool:
        """True while the current session's controller drives the unit (armed, watchdog fed)."""
        return self._session is not None and self.platform.armed and not self.platform.tripped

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

    def _authenticate(self, data, addr, kind: FrameType) -> _UnitSession | None:
        """The session (current, or pending from a handshake) under whose command key the
        COMMAND/POLL verifies; None (counted and logged) when it is foreign, forged or replayed."""
        active = self._session
        candidates = []
        if active is not None and addr == active.addr:
            candidates.append(active)
        pending = self._pending.get(addr)
        if pending is not None:
            candidates.append(pending)
        sess = next((c for c in candidates if protocol.verify(data, c.keys.command)), None)
        if sess is not None:
            return sess
        old = next((r for r in self._retired if r.addr == addr and protocol.verify(data, r.keys.command)), None)
        if old is None and not candidates:
            self._reject("foreign", f"{kind.name} from {addr[0]}:{addr[1]}, which has no session "
                                    "with this unit: dropped")
        elif old is None:
            self._reject("mac", f"{kind.name} from {addr[0]}:{addr[1]} whose MAC does not verify: dropped")
        else:   # replayed, or (a few) in flight across the controller's own new handshake
            self._reject("replay", f"{kind.name} of a finished session from {addr[0]}:{addr[1]} "
                                   "(replayed, or in flight across a new handshake): dropped")
        return None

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

    def _take_session(self, sess: _UnitSession, addr) -> bool:
        """A pending session proved its handshake: it becomes the unit's, unless another
        controller drives the unit (a takeover, refused). True when `sess` is the unit's session."""
        active = self._session
        if sess is active:
            return True
        if active is not None and active.addr != addr and self._bound_and_driven():
            self._reject("foreign", f"takeover by {addr[0]}:{addr[1]} refused: the unit is bound to "
                                    f"{active.addr[0]}:{active.addr[1]}, which drives it")
            return False
        self._promote(sess)
        return True

    def _fresh(self, msg, sess: _UnitSession, kind: FrameType) -> bool:
        """True for a message newer than the session's last (its seq is then taken); a copy of
        the last command (safe() repeats it) or an older one is counted and ignored."""
        if msg.seq > sess.last_rx_seq:
            sess.last_rx_seq = msg.seq
            return True
        self._count("commands_stale")
        if isinstance(msg, CommandMsg) and msg.seq == sess.cmd_ack:
            self._count("duplicates")
        else:
            self._reject("replay", f"{kind.name} #{msg.seq} not newer than #{sess.last_rx_seq} "
                                   "(replayed or reordered): ignored")
        return False

    def _apply_command(self, msg: CommandMsg, sess: _UnitSession, now: float) -> bool:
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

    def _hello(self, data, addr, now: float) -> None:
        try:
            msg = protocol.decode(data, self._hs_key, FrameType.HELLO)
        except ProtocolError as exc:
            self._reject("forged_hello" if exc.reason == "mac" else exc.reason,
                         f"HELLO from {addr[0]}:{addr[1]} refused: {exc}")
            return
        assert isinstance(msg, HelloMsg)
        if msg.nonce in self._nonce_set:
            self._reject("replay", f"HELLO from {addr[0]}:{addr[1]} with a nonce seen before (replayed): ignored")
            return
        if len(self._nonces) == self._nonces.maxlen:
            self._nonce_set.discard(self._nonces[0])
        self._nonces.append(msg.nonce)
        self._nonce_set.add(msg.nonce)
        for a in [a for a, p in self._pending.items() if now - p.created > _PENDING_TTL_S]:
            del self._pending[a]
        unit_nonce = os.urandom(protocol.NONCE_SIZE)
        keys = protocol.derive_session(self._key, msg.nonce, unit_nonce, self.boot_id)
        self._pending.pop(addr, None)
        self._pending[addr] = _UnitSession(addr, keys, now)
        while len(self._pending) > _PENDING_MAX:
            self._pending.popitem(last=False)
        self._count("hellos")
        self._send(protocol.encode_welcome(self._hs_key, WelcomeMsg(msg.nonce, unit_nonce, self.boot_id,
                                                                     self.status)), addr)

    def _promote(self, sess: _UnitSession) -> None:
        """A controller proved its handshake: its session becomes the unit's (SENSOR frames go
        there, its commands are taken)."""
        del self._pending[sess.addr]
        old = self._session
        if old is not None:
            self._retired.append(old)
        self._session = sess
        self._count("sessions")
        log.info("I/O unit: session with %s:%d", sess.addr[0], sess.addr[1])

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

    def _end_silent_session(self, now: float) -> None:
        sess = self._session
        if sess is not None and now - self._peer_seen > self.peer_timeout_s:
            log.info("I/O unit: controller %s:%d silent for %.1f s: session ended, SENSOR frames stop",
                     sess.addr[0], sess.addr[1], self.peer_timeout_s)
            self._retired.append(sess)
            self._session = None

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
