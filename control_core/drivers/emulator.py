"""A stand-in for the platform's I/O unit: the protocol of ``docs/PROTOCOL.md`` served on a UDP
socket, with a simulated platform behind it.

``Emulator(cfg, driver)`` wraps any in-process :class:`~control_core.drivers.base.Driver` whose
``read()`` advances the platform by one period and samples it (the SimulatorDriver, or a test
double), and behaves like the I/O unit:

- free-running (default): samples every 1/rate_hz s on absolute deadlines and sends a SENSOR
  frame to its peer; applies each valid new COMMAND as it arrives; zeroes its valve outputs by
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

import numpy as np

from . import protocol
from .base import Driver
from .protocol import CommandMsg, HelloMsg, ProtocolError, SensorMsg, Status, seq_diff

log = logging.getLogger(__name__)

DEFAULT_PORT = 9900
_MAX_CATCH_UP = 5  # periods; further behind than this, the schedule restarts from now


class Emulator:
    """The I/O unit: UDP server of the protocol with ``driver`` as the platform behind it.

    Parameters
    ----------
    cfg : Config; ``cfg.actuator.u_max_v`` is the valve output range (V) and
        ``cfg.control.rate_hz`` the default sampling rate.
    driver : in-process Driver; ``read()`` must advance the platform by 1/rate_hz s.
    host, port : where to listen (port 0: an ephemeral port, see :attr:`port`).
    rate_hz : Hz, sampling rate (default cfg.control.rate_hz).
    lockstep : advance one period per COMMAND instead of in real time.
    watchdog_s : s, valves zeroed when no valid new COMMAND arrives for this long.
    peer_timeout_s : s, SENSOR frames stop when nothing valid came from the peer for this long.
    """

    def __init__(self, cfg, driver: Driver, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 rate_hz: float | None = None, lockstep: bool = False, watchdog_s: float = 0.05,
                 peer_timeout_s: float = 1.0):
        rate = cfg.control.rate_hz if rate_hz is None else float(rate_hz)
        if not (math.isfinite(rate) and 0 < rate <= 5000):
            raise ValueError(f"rate_hz = {rate_hz!r} Hz must be in (0, 5000]")
        if not (math.isfinite(watchdog_s) and watchdog_s > 0):
            raise ValueError(f"watchdog_s = {watchdog_s!r} s must be a finite number > 0")
        if not (math.isfinite(peer_timeout_s) and peer_timeout_s > 0):
            raise ValueError(f"peer_timeout_s = {peer_timeout_s!r} s must be a finite number > 0")
        self.cfg = cfg
        self.driver = driver
        self.host = host
        self.rate_hz = rate
        self.period = 1.0 / rate
        self.lockstep = bool(lockstep)
        self.watchdog_s = float(watchdog_s)
        self.peer_timeout_s = float(peer_timeout_s)
        self.u_max_v = float(cfg.actuator.u_max_v)
        self._requested_port = int(port)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()   # guards the counters and fault injection

        self.boot_id = int.from_bytes(os.urandom(4), "little")
        self._t0 = 0.0
        self._valves = np.zeros(6)
        self._enabled = False
        self._armed = False
        self._tripped = False
        self._last_cmd_time = 0.0
        self._last_cmd_seq: int | None = None
        self._peer = None
        self._peer_session: int | None = None
        self._peer_seen = 0.0
        self._seq = 0
        self._rejected_since_sensor = False
        self._drop_next = 0
        self._sample: tuple[np.ndarray, np.ndarray] | None = None
        self._sample_time = 0.0
        self._steps = 0
        self.fault: str | None = None
        self.last_trip_after_s: float | None = None  # s from the last valid command to zero valves
        self._counters = {
            "commands_received": 0,   # valid new COMMAND frames applied
            "commands_rejected": 0,   # datagrams refused (any reason), see rejected_by_reason
            "commands_stale": 0,      # valid COMMANDs not newer than the last applied: ignored
            "hellos": 0,
            "watchdog_trips": 0,
            "sensor_sent": 0,
            "sensor_dropped": 0,      # by fault injection (drop_sensor_frames)
            "send_errors": 0,
            "overruns": 0,            # free-running: periods the schedule fell behind
            "steps": 0,               # plant periods advanced
            "commands_refused_fault": 0,  # valid COMMANDs not applied: the platform failed
        }
        self._rejected_by_reason = {r: 0 for r in ProtocolError.REASONS + ("range",)}

    # ------------------------------------------------------------------ public
    def start(self) -> "Emulator":
        """Bind the socket and start the I/O unit's thread; returns self."""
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
        self._last_cmd_time = self._t0
        self._peer_seen = self._t0
        self.driver.write(self._valves.copy())
        if self.lockstep:
            self._advance()   # the first sample, as the controller's first read() of the simulator
        self._thread = threading.Thread(target=self._run, name="io-unit-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread, zero the valves, make the plant driver safe and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._valves = np.zeros(6)
        self._enabled = False
        try:
            self.driver.safe()
        finally:
            if self._sock is not None:
                self._sock.close()

    def __enter__(self) -> "Emulator":
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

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
    def valves(self) -> np.ndarray:
        """The valve outputs currently applied to the platform, shape (6,), V."""
        return self._valves.copy()

    @property
    def status(self) -> int:
        """The :class:`~control_core.drivers.protocol.Status` flags as they would be sent now."""
        return ((protocol.WATCHDOG_TRIPPED if self._tripped else 0)
                | (protocol.VALVES_ENABLED if self._enabled else 0)
                | (protocol.ARMED if self._armed else 0)
                | (protocol.LOCKSTEP if self.lockstep else 0)
                | (protocol.COMMAND_REJECTED if self._rejected_since_sensor else 0))

    def stats(self) -> dict:
        """Counters since start, plus the rejection reasons and the current state."""
        with self._lock:
            out = dict(self._counters)
            out["rejected_by_reason"] = {k: v for k, v in self._rejected_by_reason.items() if v}
        out["status"] = [f.name for f in Status if self.status & f]
        out["valves_v"] = self.valves.tolist()
        out["peer"] = None if self._peer is None else f"{self._peer[0]}:{self._peer[1]}"
        out["fault"] = self.fault
        out["last_trip_after_s"] = self.last_trip_after_s
        return out

    @property
    def commands_received(self) -> int:
        return self._counters["commands_received"]

    @property
    def commands_rejected(self) -> int:
        return self._counters["commands_rejected"]

    @property
    def watchdog_trips(self) -> int:
        return self._counters["watchdog_trips"]

    def drop_sensor_frames(self, n: int = 1) -> None:
        """Fault injection: the next n SENSOR frames are not sent (their seq is used up), as if
        lost on the wire. For testing the controller's loss detection."""
        with self._lock:
            self._drop_next += int(n)

    # ------------------------------------------------------------------ the I/O unit
    def _count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._counters[key] += n

    def _reject(self, reason: str, why: str) -> None:
        with self._lock:
            self._counters["commands_rejected"] += 1
            self._rejected_by_reason[reason] += 1
        self._rejected_since_sensor = True
        log.debug("rejected frame: %s", why)

    def _set_valves(self, u: np.ndarray, enabled: bool) -> None:
        self._valves = u
        self._enabled = enabled
        self.driver.write(u.copy())

    def _handle(self, data, addr, now: float) -> bool:
        """One datagram. Returns True when lockstep must advance (a new COMMAND)."""
        try:
            msg = protocol.decode(data)
        except ProtocolError as exc:
            self._reject(exc.reason, str(exc))
            return False
        if isinstance(msg, HelloMsg):
            if addr != self._peer or msg.session != self._peer_session:
                self._last_cmd_seq = None   # a new controller: its command seq starts afresh
                log.info("peer %s (session %08x)", addr, msg.session)
            self._peer, self._peer_session, self._peer_seen = addr, msg.session, now
            self._count("hellos")
            if self.lockstep and self._sample is not None:
                self._send_sensor()
            return False
        if not isinstance(msg, CommandMsg):
            self._reject("type", f"SENSOR frame from {addr}: the I/O unit takes COMMAND and HELLO")
            return False
        lim = self.u_max_v
        if not all(-lim <= v <= lim for v in msg.valves_v):
            self._reject("range", f"valve voltages {msg.valves_v} outside ±{lim} V")
            return False
        if addr != self._peer:
            self._last_cmd_seq = None
            self._peer, self._peer_session = addr, None
            log.info("peer %s (by COMMAND)", addr)
        self._peer_seen = now
        if self._last_cmd_seq is not None and seq_diff(msg.seq, self._last_cmd_seq) <= 0:
            self._count("commands_stale")
            return False
        self._last_cmd_seq = msg.seq
        self._last_cmd_time = now
        self._armed = True
        self._tripped = False
        if self.fault is not None:
            self._count("commands_refused_fault")
            return False
        if msg.enable:
            self._set_valves(np.array(msg.valves_v), True)
        else:
            self._set_valves(np.zeros(6), False)
        self._count("commands_received")
        return True

    def _check_watchdog(self, now: float) -> None:
        if self._armed and not self._tripped and now - self._last_cmd_time >= self.watchdog_s:
            self._tripped = True
            self._set_valves(np.zeros(6), False)
            self._count("watchdog_trips")
            self.last_trip_after_s = time.monotonic() - self._last_cmd_time
            log.warning("watchdog: no valid command for %.0f ms, valves zeroed",
                        self.last_trip_after_s * 1e3)

    def _advance(self) -> None:
        """One period of the platform with the valves applied now, then a sample."""
        frame = self.driver.read()
        self._steps += 1
        self._count("steps")
        self._sample = (np.asarray(frame.lvdt_v, dtype=float), np.asarray(frame.gyro_v, dtype=float))
        self._sample_time = time.monotonic()

    def _send_sensor(self) -> None:
        if self._sample is None or self._peer is None:
            return
        self._seq = (self._seq + 1) % protocol.SEQ_MOD or 1
        with self._lock:
            if self._drop_next > 0:
                self._drop_next -= 1
                self._counters["sensor_dropped"] += 1
                return
            trips = self._counters["watchdog_trips"]
            n_rejected = self._counters["commands_rejected"]
        t_us = (round(self._steps * self.period * 1e6) if self.lockstep
                else round((time.monotonic() - self._t0) * 1e6))
        lvdt, gyro = self._sample
        try:
            data = protocol.encode_sensor(SensorMsg(
                self._seq, t_us, self.boot_id, self._last_cmd_seq or 0, self.status,
                n_rejected, trips, tuple(lvdt.tolist()), tuple(gyro.tolist())))
        except ProtocolError as exc:
            self._plant_fault(f"the platform's sensors gave {exc}")
            return
        self._rejected_since_sensor = False
        try:
            self._sock.sendto(data, self._peer)
            self._count("sensor_sent")
        except OSError:
            self._count("send_errors")

    def _plant_fault(self, why: str) -> None:
        """The simulated platform failed: valves zero, no more SENSOR frames (the controller sees
        its frames stop and halts on lost frames)."""
        if self.fault is None:
            log.error("emulator fault: %s", why)
        self.fault = why
        self._set_valves(np.zeros(6), False)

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
                if self.lockstep and self.fault is None:
                    self._step_and_send()
            now = time.monotonic()

    def _step_and_send(self) -> None:
        try:
            self._advance()
        except Exception as exc:  # the plant refused (e.g. a pose outside its range)
            self._plant_fault(f"{type(exc).__name__}: {exc}")
            return
        self._send_sensor()

    def _run(self) -> None:
        try:
            self._serve()
        except Exception as exc:  # never leave the valves driven by a dead I/O unit thread
            log.exception("emulator thread failed")
            self.fault = f"emulator thread failed: {type(exc).__name__}: {exc}"
            self._valves = np.zeros(6)
            self._enabled = False
            try:
                self.driver.safe()
            except Exception:
                log.exception("driver.safe() failed")

    def _serve(self) -> None:
        poller = select.poll()
        poller.register(self._sock, select.POLLIN)
        next_tick = time.monotonic() + self.period
        while not self._stop.is_set():
            now = time.monotonic()
            if self._peer is not None and now - self._peer_seen > self.peer_timeout_s:
                log.info("peer %s silent for %.1f s: SENSOR frames stop", self._peer, self.peer_timeout_s)
                self._peer, self._peer_session = None, None
            wake = now + 0.05
            if self._armed and not self._tripped:
                wake = min(wake, self._last_cmd_time + self.watchdog_s)
            if not self.lockstep:
                wake = min(wake, next_tick)
            timeout_ms = max(0.0, (wake - now) * 1000.0)
            if poller.poll(timeout_ms):
                self._drain(time.monotonic())
            now = time.monotonic()
            self._check_watchdog(now)
            if self.lockstep or now < next_tick or self.fault is not None:
                continue
            behind = int((now - next_tick) / self.period)
            if behind > _MAX_CATCH_UP:
                self._count("overruns", behind)
                next_tick = now
            while next_tick <= now and not self._stop.is_set() and self.fault is None:
                if now - next_tick > self.period:
                    self._count("overruns")
                self._step_and_send()
                next_tick += self.period
