"""The hardware driver: the platform's I/O unit over UDP (protocol in ``docs/PROTOCOL.md``).

``UdpHardwareDriver("udp://host:port", key=...)`` implements
:class:`~control_core.hardware.interface.Driver`: ``read()`` returns the newest SENSOR frame (volts, as
the hardware gives them), ``write(u)`` sends a COMMAND with enable=1, ``safe()`` sends enable=0
with zero valves. Every datagram is authenticated (HMAC with the shared key and a per-session
nonce) and fresh (strictly increasing sequence numbers). Lost, late, out-of-order and duplicate
frames, refused datagrams (bad MAC, foreign source, replays, malformed) and the unit's own
alarms are detected and counted (:meth:`UdpHardwareDriver.stats`, :meth:`link_stats`); a unit
restart, a command acknowledgement that does not match and the unit's watchdog or valve-disable
while the valves are driven are faults (``SensorFrame.fault``: the loop halts with that text).
"""
from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from . import protocol
from ..interface import Driver, SensorFrame
from .protocol import FrameType, LinkEvents, ProtocolError, SensorMsg
from .keys import link_key
from .sequencing import unit_fault
from .session import SessionHandshake
from .stats import DelayBaseline, LinkCounters
from .transport import UdpTransport, parse_udp_url

log = logging.getLogger("control_core.hardware.udp")

__all__ = ["UdpHardwareDriver", "build_from_url"]

_NAN6 = np.full(6, np.nan)
_NAN3 = np.full(3, np.nan)
_HELLO_MIN_INTERVAL_S = 0.05   # a lost link is probed with a HELLO at most this often
_STANDBY_TTL_S = 1.5           # a probe's WELCOME is usable this long (the unit forgets it after 2 s)


def _check_limits(timeout: float, late_after: float, connect_timeout: float, u_max_v, safe_repeats: int,
                  max_unacked: int, *, given: tuple) -> None:
    """ValueError naming the first of the driver's limits that is out of range (`given`: the
    timeout, late_after and connect_timeout as passed, for the message)."""
    if not (math.isfinite(timeout) and timeout >= 0):
        raise ValueError(f"timeout = {given[0]!r} s must be a finite number >= 0")
    if not (math.isfinite(late_after) and late_after > 0):
        raise ValueError(f"late_after = {given[1]!r} s must be a finite number > 0")
    if not (math.isfinite(connect_timeout) and connect_timeout >= 0):
        raise ValueError(f"connect_timeout = {given[2]!r} s must be a finite number >= 0")
    if u_max_v is not None and not (math.isfinite(u_max_v) and u_max_v > 0):
        raise ValueError(f"u_max_v = {u_max_v!r} V must be a finite number > 0")
    if safe_repeats < 1:
        raise ValueError(f"safe_repeats = {safe_repeats} must be >= 1")
    if max_unacked < 1:
        raise ValueError(f"max_unacked = {max_unacked} must be >= 1")


def _valve_problem(arr: np.ndarray, vals: list | None, limit: float, u_max_v) -> str:
    """What is wrong with valve voltages that failed the range check: the shape, the links whose
    values are not finite, or the links beyond ±u_max_v V."""
    if vals is None:
        return f"valve voltages must have shape (6,), got {arr.shape}"
    if not all(math.isfinite(v) and abs(v) <= protocol.F32_MAX for v in vals):
        bad = [i + 1 for i, v in enumerate(vals) if not (math.isfinite(v) and abs(v) <= protocol.F32_MAX)]
        return f"valve voltages of links {bad} are not finite: {vals} V"
    bad = [i + 1 for i, v in enumerate(vals) if abs(v) > limit]
    return f"valve voltages of links {bad} exceed ±{u_max_v} V: {vals} V"


class UdpHardwareDriver(SessionHandshake, Driver):
    """The controller's side of the I/O unit protocol.

    Parameters
    ----------
    url : "udp://HOST:PORT" of the I/O unit.
    timeout : s (default: one period). With a free-running unit, how late past its due time (one
        period after the previous frame, on the unit's clock) a frame may come before it counts
        as missing; successive missing frames are judged one period apart. In lockstep, the
        longest one ``read()`` waits.
    key : the shared key (bytes, at least 16); :func:`link_key` reads it from the configuration.
    rate_hz : Hz, the I/O unit's sampling rate (default 100, the paper's), sets the default
        timeout and ``late_after``.
    late_after : s, a frame whose transport delay exceeds the smallest one seen by more than
        this is reported late (default: half a period). Not judged in lockstep (no real time).
    u_max_v : V, |u_i| above this is refused by ``write`` (default: no range check here; the
        I/O unit checks its own range).
    safe_repeats : how many copies of the enable=0 COMMAND ``safe()`` sends (UDP is lossy; the
        copies share one seq, so the unit applies one and ignores the rest).
    max_unacked : commands the unit may leave unacknowledged before it is a fault.
    connect_timeout : s, the longest ``read()`` waits while no frame of a session has arrived yet
        (the handshake and the first sample).
    bind : (host, port) to bind locally (default: an ephemeral port on any address).
    """

    mode = "hardware"

    def __init__(self, url: str, timeout: float | None = None, *, key: bytes, rate_hz: float = 100.0,
                 late_after: float | None = None, u_max_v: float | None = None,
                 safe_repeats: int = 3, max_unacked: int = 3, connect_timeout: float = 1.0,
                 bind: tuple[str, int] | None = None):
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz = {rate_hz!r} Hz must be a finite number > 0")
        try:
            self._key = protocol.check_key(key)
        except ProtocolError as exc:
            raise ValueError(str(exc)) from None
        self.url = url
        self.address = parse_udp_url(url)
        self.period = 1.0 / rate_hz
        self._set_limits(timeout, late_after, u_max_v, safe_repeats, max_unacked, connect_timeout)
        self._hs_key = protocol.handshake_key(self._key)
        self._transport = UdpTransport(self.address, bind)
        self._peer = self._transport.peer
        self._send = self._transport.send
        self._recv = self._transport.recv
        self._send_lock = threading.Lock()
        self._closed = False
        self._counters = LinkCounters(LinkEvents(log, "I/O link (controller)"))
        self._stats = self._counters.counts      # the hot path counts straight into the dict
        self._reject = self._counters.reject
        self._note_fault = self._counters.note_fault
        self._init_session_state()
        self._init_stream_state()
        self._hello()

    def _set_limits(self, timeout, late_after, u_max_v, safe_repeats, max_unacked, connect_timeout) -> None:
        """Validate and keep the link's time limits and ranges (ValueError naming the bad one)."""
        period = self.period
        self.timeout = period if timeout is None else float(timeout)
        self.late_after = 0.5 * period if late_after is None else float(late_after)
        self.connect_timeout = float(connect_timeout)
        _check_limits(self.timeout, self.late_after, self.connect_timeout, u_max_v, safe_repeats, max_unacked,
                      given=(timeout, late_after, connect_timeout))
        self.u_max_v = u_max_v
        self._limit = protocol.F32_MAX if u_max_v is None else float(u_max_v)
        self.safe_repeats = int(safe_repeats)
        self.max_unacked = int(max_unacked)

    def _init_stream_state(self) -> None:
        """No sensor frame received yet."""
        self._last_seq: int | None = None       # newest sensor seq received (this boot)
        self._last_t_io: float | None = None    # its I/O unit timestamp, s
        self._returned_seq = 0                  # seq of the last frame read() returned
        self._gap = 0                           # frames never received since the last return
        self._missed = 0                        # timeouts since the last frame received
        self._baseline = DelayBaseline()
        self._last_status = 0
        self._last_msg: SensorMsg | None = None
        self._trips_seen: int | None = None

    @classmethod
    def from_config(cls, cfg, url: str, timeout: float | None = None, **kw) -> "UdpHardwareDriver":
        """The driver for a configured platform: the key from :func:`link_key`, rate from
        cfg.control.rate_hz, range ±cfg.actuator.u_max_v, the [hardware.udp] limits."""
        if "key" not in kw:
            kw["key"] = link_key(cfg)
        kw.setdefault("max_unacked", cfg.hardware.udp.max_unacked_commands)
        kw.setdefault("connect_timeout", cfg.hardware.udp.connect_timeout_s)
        return cls(url, timeout, rate_hz=cfg.control.rate_hz, u_max_v=cfg.actuator.u_max_v, **kw)

    # ------------------------------------------------------------------ sending
    def _command(self, enable: bool, u, repeats: int = 1) -> None:
        with self._send_lock:
            driving = enable and any(v != 0.0 for v in u)
            self._driving = driving
            self._sent_since_read = True
            s = self._session
            if s is None:
                return   # no session: nothing can be commanded (the unit's watchdog holds)
            self._tx_seq += 1
            seq = self._tx_seq
            data = protocol.encode_command(s.keys.command, seq, self._last_seq or 0, enable, u)
            for _ in range(repeats):
                self._send(data)
            self._ledger.record(seq, enable, driving)
            self._stats["commands_sent"] += 1

    def write(self, u: np.ndarray) -> None:
        """Send six valve voltages u, shape (6,), V, with enable=1.

        Non-finite values, a wrong shape or |u_i| > u_max_v: enable=0 with zero valves is sent
        instead and ValueError is raised (nothing is clipped; no NaN reaches a valve).
        """
        if self._closed:
            raise RuntimeError("UdpHardwareDriver is closed")
        arr = np.asarray(u, dtype=float)
        vals = arr.tolist() if arr.shape == (6,) else None
        limit = self._limit
        # NaN fails both comparisons, so the fast path admits finite values within range only.
        if vals is not None and all(-limit <= v <= limit for v in vals):
            self._command(True, vals)
            return
        problem = _valve_problem(arr, vals, limit, self.u_max_v)
        self.safe()
        raise ValueError(problem + "; enable=0 sent instead")

    def safe(self) -> None:
        """Close every valve: COMMAND enable=0, u = 0, sent ``safe_repeats`` times (one seq)."""
        if self._closed:
            return
        self._command(False, (0.0,) * 6, self.safe_repeats)
        self._stats["safe_sent"] += 1

    # ------------------------------------------------------------------ receiving
    def _ingest(self, data, addr, arrival: float):
        """Validate one datagram; returns (SensorMsg, delay s) when it is a new frame, else None."""
        if addr[:2] != self._peer:
            self._reject("foreign", f"datagram from {addr[0]}:{addr[1]}, not the I/O unit at "
                                    f"{self._peer[0]}:{self._peer[1]}: dropped")
            return None
        try:
            kind = protocol.frame_type(data)
        except ProtocolError as exc:
            self._reject(exc.reason, f"malformed datagram: {exc}")
            return None
        if kind is FrameType.WELCOME:
            self._welcome(data)
            return None
        if kind is not FrameType.SENSOR:
            self._reject("type", f"{kind.name} frame: the controller takes SENSOR and WELCOME only")
            return None
        s = self._session
        if s is None:
            self._reject("no_session", "SENSOR frame before any session: dropped")
            return None
        if not protocol.verify(data, s.keys.sensor):
            retired = self._retired
            if retired is not None and protocol.verify(data, retired.sensor):
                self._stats["previous_session"] += 1   # in flight across a new handshake: harmless
                return None
            self._reject("mac", "SENSOR frame whose MAC does not verify with this session's key: dropped")
            return None
        try:
            msg = protocol.decode_fields(data, kind)
        except ProtocolError as exc:
            self._reject(exc.reason, f"SENSOR frame refused: {exc}")
            return None
        if msg.boot_id != s.boot_id:
            self._reject("field", f"SENSOR frame with boot id {msg.boot_id:08x} in a session with "
                                  f"{s.boot_id:08x}: dropped")
            return None
        if self._last_seq is not None:
            d = msg.seq - self._last_seq
            if d <= 0:
                if d == 0:
                    self._stats["duplicates"] += 1
                else:
                    self._stats["out_of_order"] += 1
                    self._counters.rejected_by_reason["replay"] += 1
                    self._counters.events.note("replayed", f"SENSOR frame #{msg.seq} older than #{self._last_seq} "
                                                  "(reordered or replayed): dropped")
                return None
            self._gap += d - 1
            self._stats["lost"] += d - 1
        self._last_seq = msg.seq
        self._last_t_io = msg.timestamp_us * 1e-6
        self._missed = 0
        self._standby = None
        self._stats["frames_received"] += 1
        delay = self._baseline.update(arrival, arrival - self._last_t_io)
        return msg, delay

    def _deadline(self, now_mono: float, now_wall: float) -> tuple[float, bool]:
        """(monotonic deadline of this read, judged against the unit's schedule)."""
        s = self._session
        if s is None or self._last_t_io is None or self._stats["frames_returned"] == 0:
            return now_mono + max(self.timeout, self.connect_timeout), False
        if s.lockstep:
            return now_mono + self.timeout, False
        # Free-running: the next frame is due one period after the previous one on the unit's
        # clock (mapped to ours through the smallest transport delay seen); it is missing when it
        # is `timeout` past that. Successive misses step along the same schedule, one period
        # apart, however late the loop calls read().
        due_wall = self._last_t_io + self._baseline.offset + (1 + self._missed) * self.period
        return now_mono + (due_wall + self.timeout - now_wall), True

    def read(self) -> SensorFrame:
        """The newest SENSOR frame not returned before.

        When no message went to the unit since the previous read (no write), a POLL is sent
        first: it keeps the session alive and, in lockstep, asks for a sample. A free-running
        unit's frame counts as missing when it is ``timeout`` past its due time (one period
        after the previous frame on the unit's clock); then valid=False with NaN values (lost =
        0: the gap is reported by the next frame that arrives). ``fault`` is set when the link or
        the unit is faulty (see the module's docstring).
        """
        if self._closed:
            raise RuntimeError("UdpHardwareDriver is closed")
        now = time.monotonic()
        self._keep_alive(now)
        deadline, scheduled = self._deadline(now, time.time())
        best = self._newest_frame(deadline)
        if best is None:
            return self._missing_frame(scheduled)
        return self._frame_of(*best)

    def _keep_alive(self, now: float) -> None:
        """Before waiting: a HELLO while there is no session (at most one per connect timeout),
        else a POLL when nothing went to the unit since the previous read."""
        if self._session is None:
            if now - self._hello_at >= max(self.connect_timeout, _HELLO_MIN_INTERVAL_S):
                self._hello()
        elif not self._sent_since_read:
            self._poll_unit()
        self._sent_since_read = False

    def _newest_frame(self, deadline: float) -> tuple[SensorMsg, float] | None:
        """(message, transport delay s) of the newest new SENSOR frame that arrives by the
        monotonic `deadline` (older ones queued with it are counted as superseded), or None; it
        returns early when a fault is pending."""
        best = None
        while True:
            while (got := self._recv()) is not None:
                new = self._ingest(*got)
                if new is not None:
                    if best is not None:
                        self._stats["superseded"] += 1
                    best = new
            if best is not None or self._pending_fault is not None:
                return best
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._transport.wait(remaining)

    def _missing_frame(self, scheduled: bool) -> SensorFrame:
        """No frame in time: an invalid frame of NaN values; the session is probed or renewed."""
        self._stats["timeouts"] += 1
        self._missed += 1
        standby, self._standby = self._standby, None
        if standby is not None and time.monotonic() - standby[1] < _STANDBY_TTL_S:
            # The unit answered our probe but still sends nothing under the old session: it
            # has lost it (its peer timeout). Continue with the new one.
            self._establish(standby[0])
        elif self._nonce is None or time.monotonic() - self._hello_at >= _HELLO_MIN_INTERVAL_S:
            # The unit may have lost our session (restart, peer timeout): probe with a HELLO.
            self._hello()
        fault = self._take_fault()
        return SensorFrame(seq=self._returned_seq, timestamp=math.nan, lvdt_v=_NAN6.copy(),
                           gyro_v=_NAN3.copy(), lost=0, late=False, valid=False, fault=fault,
                           extra={"timeout": True, "scheduled": scheduled})

    def _frame_of(self, msg: SensorMsg, delay: float) -> SensorFrame:
        """The SensorFrame of a received SENSOR message: lateness, the gap before it, the unit's
        acknowledgement and alarms judged (:meth:`_check_unit`)."""
        lockstep = bool(msg.status & protocol.LOCKSTEP)
        late = (not lockstep) and delay > self.late_after
        if late:
            self._stats["late"] += 1
        if not lockstep and delay > self._counters.max_delay:
            self._counters.max_delay = delay
        lost, self._gap = self._gap, 0
        self._returned_seq = msg.seq
        self._last_status = msg.status
        self._last_msg = msg
        self._stats["frames_returned"] += 1
        fault = self._take_fault() or self._check_unit(msg)
        if fault is not None:
            self._stats["faults"] += 1
        return SensorFrame(
            seq=msg.seq, timestamp=msg.timestamp_us * 1e-6,
            lvdt_v=np.array(msg.lvdt_v), gyro_v=np.array(msg.gyro_v),
            lost=lost, late=late, valid=True, fault=fault,
            extra={"status": msg.status, "cmd_ack": msg.cmd_ack, "delay_s": delay,
                   "watchdog_tripped": bool(msg.status & protocol.WATCHDOG_TRIPPED),
                   "valves_enabled": bool(msg.status & protocol.VALVES_ENABLED),
                   "io_rejected": msg.rx_rejected, "io_watchdog_trips": msg.watchdog_trips})

    def _take_fault(self) -> str | None:
        fault, self._pending_fault = self._pending_fault, None
        if fault is not None:
            self._note_fault("unit_restart")
        return fault

    def _check_unit(self, msg: SensorMsg) -> str | None:
        """The unit's acknowledgement and alarms against what this driver sent: a fault or None."""
        trips_before, self._trips_seen = self._trips_seen, msg.watchdog_trips
        found = unit_fault(msg, trips_before, self._driving, self._ledger, self._send_lock, self.max_unacked)
        if found is None:
            return None
        self._note_fault(found[0])
        return found[1]

    @property
    def paces_cycle(self) -> bool:
        """True when the I/O unit's clock sets the control cycle (free-running unit): the loop
        then starts a cycle when a frame arrives instead of on deadlines of its own, so the two
        clocks never drift out of phase. False in lockstep, where the controller paces."""
        s = self._session
        return s is None or not s.lockstep

    # ------------------------------------------------------------------ the rest
    def stats(self) -> dict:
        """Counters since construction (see the keys' comments in the source), plus the I/O
        unit's own view from the last frame returned and the largest transport delay, s."""
        return self._counters.stats(self._last_msg, send_errors=self._transport.send_errors,
                                    kernel_ts=self._transport.kernel_ts, last_seq=self._last_seq,
                                    boot_id=self._boot_id)

    def link_stats(self) -> dict:
        """The link's security and health counters: datagrams refused by kind (``bad_mac``,
        ``foreign`` source, ``replayed``, ``malformed``, ``no_session``), ``lost``, ``late``,
        ``duplicates``, ``timeouts``, ``sessions``, ``unit_restarts``, faults by kind
        (``unit_restart``, ``watchdog``, ``ack_mismatch``, ``ack_lag``, ``valves_disabled``), and
        the unit's own counts from its last frame (``io_rejected``, ``io_watchdog_trips``)."""
        return self._counters.link_stats(self._last_msg)

    @property
    def _sock(self):
        """The driver's UDP socket (its local address tells the unit who the controller is)."""
        return self._transport.sock

    def close(self) -> None:
        """Make the valves safe, then close the socket (idempotent)."""
        if self._closed:
            return
        try:
            self.safe()
        finally:
            self._closed = True
            self._transport.close()

    def __enter__(self) -> "UdpHardwareDriver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def build_from_url(u, cfg, *, payload=None, initial_pose=None) -> UdpHardwareDriver:
    """The driver of a parsed ``udp://HOST:PORT`` URL (the registry's builder), configured from
    ``cfg`` (:meth:`UdpHardwareDriver.from_config`); payload and initial pose do not apply to
    hardware."""
    host = f"[{u.target}]" if ":" in u.target else u.target
    return UdpHardwareDriver.from_config(cfg, f"udp://{host}:{u.port}")
