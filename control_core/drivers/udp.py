"""The hardware driver: the platform's I/O unit over UDP (protocol in ``docs/PROTOCOL.md``).

``UdpHardwareDriver("udp://host:port")`` implements :class:`~control_core.drivers.base.Driver`:
``read()`` returns the newest SENSOR frame (volts, as the hardware gives them), ``write(u)``
sends a COMMAND with enable=1, ``safe()`` sends enable=0 with zero valves. Lost frames (sequence
gaps), late frames (transport delay beyond ``late_after``), out-of-order and duplicate frames
and rejected (corrupt) datagrams are detected and counted in :meth:`UdpHardwareDriver.stats`.
"""
from __future__ import annotations

import logging
import math
import os
import select
import socket
import struct
import sys
import threading
import time
from urllib.parse import urlsplit

import numpy as np

from . import protocol
from .base import Driver, SensorFrame
from .protocol import ProtocolError, SensorMsg, Status, seq_diff

log = logging.getLogger(__name__)

# Kernel receive timestamps (struct timespec, CLOCK_REALTIME) tell when a datagram reached the
# socket, not when the loop got round to reading it; without them a frame that waited in the
# queue while the loop was computing would look late. Linux's SO_TIMESTAMPNS is 35 on the
# generic ABI; Python's socket module does not export it.
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_TIMESPEC = struct.Struct("@ll")
_NAN6 = np.full(6, np.nan)
_NAN3 = np.full(3, np.nan)


def parse_udp_url(url: str) -> tuple[str, int]:
    """("host", port) from "udp://host:port"; ValueError naming what is wrong."""
    parts = urlsplit(url)
    if parts.scheme != "udp":
        raise ValueError(f"hardware URL {url!r}: scheme must be udp:// (got {parts.scheme or 'none'!r})")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"hardware URL {url!r}: port must be an integer in 1..65535") from None
    if not parts.hostname or port is None or not 1 <= port <= 65535:
        raise ValueError(f"hardware URL {url!r}: expected udp://HOST:PORT with PORT in 1..65535")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"hardware URL {url!r}: no path, query or fragment allowed")
    return parts.hostname, port


class _DelayBaseline:
    """Smallest observed (arrival − I/O unit timestamp), s: the transport delay of a frame is its
    value minus this baseline. The minimum is kept over two blocks of ``block_s`` so that clock
    drift or a clock step between the two machines is absorbed within 2·block_s."""

    def __init__(self, block_s: float = 5.0):
        self.block_s = block_s
        self._prev = math.inf
        self._cur = math.inf
        self._block_start: float | None = None

    def update(self, arrival: float, raw: float) -> float:
        """Record one frame (arrival clock s, raw = arrival − t_io in s); return its delay, s."""
        if self._block_start is None:
            self._block_start = arrival
        elif arrival - self._block_start >= self.block_s:
            self._prev, self._cur, self._block_start = self._cur, math.inf, arrival
        if raw < self._cur:
            self._cur = raw
        return raw - min(self._prev, self._cur)


class UdpHardwareDriver(Driver):
    """The controller's side of the I/O unit protocol.

    Parameters
    ----------
    url : "udp://HOST:PORT" of the I/O unit.
    timeout : s, the longest ``read()`` waits for a new SENSOR frame (default: one period).
    rate_hz : Hz, the I/O unit's sampling rate (default 100, the paper's), sets the default
        timeout and ``late_after``.
    late_after : s, a frame whose transport delay exceeds the smallest one seen by more than
        this is reported late (default: half a period). Not judged in lockstep (no real time).
    u_max_v : V, |u_i| above this is refused by ``write`` (default: no range check here; the
        I/O unit checks its own range).
    safe_repeats : how many copies of the enable=0 COMMAND ``safe()`` sends (UDP is lossy; the
        copies share one seq, so the unit applies one and ignores the rest).
    bind : (host, port) to bind locally (default: an ephemeral port on the route to the unit).
    """

    mode = "hardware"

    def __init__(self, url: str, timeout: float | None = None, *, rate_hz: float = 100.0,
                 late_after: float | None = None, u_max_v: float | None = None,
                 safe_repeats: int = 3, bind: tuple[str, int] | None = None):
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz = {rate_hz!r} Hz must be a finite number > 0")
        period = 1.0 / rate_hz
        self.url = url
        self.address = parse_udp_url(url)
        self.period = period
        self.timeout = period if timeout is None else float(timeout)
        self.late_after = 0.5 * period if late_after is None else float(late_after)
        if not (math.isfinite(self.timeout) and self.timeout >= 0):
            raise ValueError(f"timeout = {timeout!r} s must be a finite number >= 0")
        if not (math.isfinite(self.late_after) and self.late_after > 0):
            raise ValueError(f"late_after = {late_after!r} s must be a finite number > 0")
        if u_max_v is not None and not (math.isfinite(u_max_v) and u_max_v > 0):
            raise ValueError(f"u_max_v = {u_max_v!r} V must be a finite number > 0")
        if safe_repeats < 1:
            raise ValueError(f"safe_repeats = {safe_repeats} must be >= 1")
        self.u_max_v = u_max_v
        self._limit = protocol.F32_MAX if u_max_v is None else float(u_max_v)
        self.safe_repeats = int(safe_repeats)

        family = socket.AF_INET6 if ":" in self.address[0] else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            if bind is not None:
                self._sock.bind(bind)
            # connect(): the kernel drops datagrams from any other source, and send() needs no address.
            self._sock.connect(self.address)
            self._sock.setblocking(False)
            self._kernel_ts = False
            if _SO_TIMESTAMPNS is not None:
                try:
                    self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                    self._kernel_ts = True
                except OSError:
                    log.info("no kernel receive timestamps; late detection uses the read time")
        except OSError:
            self._sock.close()
            raise
        self._poll = select.poll()
        self._poll.register(self._sock, select.POLLIN)
        self._buf = bytearray(2048)
        self._anc = socket.CMSG_SPACE(_TIMESPEC.size)

        self._send_lock = threading.Lock()
        self._session = int.from_bytes(os.urandom(4), "little")
        self._cmd_seq = 0
        self._sent_since_read = False
        self._closed = False

        self._boot_id: int | None = None
        self._last_seq: int | None = None       # newest sensor seq received
        self._returned_seq = 0                  # seq of the last frame read() returned
        self._gap = 0                           # frames never received since the last return
        self._baseline = _DelayBaseline()
        self._last_status = 0
        self._last_msg: SensorMsg | None = None
        self._stats = {
            "frames_received": 0,     # valid new SENSOR frames
            "frames_returned": 0,     # returned by read()
            "lost": 0,                # sequence gaps: frames never received
            "late": 0,                # returned frames whose transport delay exceeded late_after
            "out_of_order": 0,        # older than the newest received: discarded
            "duplicates": 0,          # same seq as the newest received: discarded
            "superseded": 0,          # received but a newer one arrived before read(): skipped
            "timeouts": 0,            # read() with no new frame within timeout
            "rejected": 0,            # undecodable datagrams (all reasons)
            "unexpected": 0,          # valid frames of a type the controller does not accept
            "resyncs": 0,             # the I/O unit restarted (boot_id changed)
            "refused": 0,             # ICMP port unreachable: nothing listens at the URL
            "commands_sent": 0,
            "hellos_sent": 0,
            "safe_sent": 0,
            "send_errors": 0,
        }
        self._rejected_by_reason = {r: 0 for r in ProtocolError.REASONS}
        self._max_delay = 0.0
        self._hello()

    @classmethod
    def from_config(cls, cfg, url: str, timeout: float | None = None, **kw) -> "UdpHardwareDriver":
        """The driver for a configured platform: rate from cfg.control.rate_hz, range ±cfg.actuator.u_max_v."""
        return cls(url, timeout, rate_hz=cfg.control.rate_hz, u_max_v=cfg.actuator.u_max_v, **kw)

    # ------------------------------------------------------------------ sending
    def _send(self, data: bytes) -> bool:
        try:
            self._sock.send(data)
            return True
        except (BlockingIOError, ConnectionRefusedError, InterruptedError):
            # A full send buffer or a pending ICMP error: this datagram is lost, as on a wire.
            self._stats["send_errors"] += 1
            return False

    def _hello(self) -> None:
        with self._send_lock:
            if self._send(protocol.encode_hello(self._session)):
                self._stats["hellos_sent"] += 1
            self._sent_since_read = True

    def _command(self, enable: bool, u, repeats: int = 1) -> None:
        with self._send_lock:
            self._cmd_seq = (self._cmd_seq + 1) % protocol.SEQ_MOD or 1
            data = protocol.encode_command(self._cmd_seq, self._last_seq or 0, enable, u)
            for _ in range(repeats):
                self._send(data)
            self._stats["commands_sent"] += 1
            self._sent_since_read = True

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
        if vals is None:
            problem = f"valve voltages must have shape (6,), got {arr.shape}"
        elif not all(math.isfinite(v) and abs(v) <= protocol.F32_MAX for v in vals):
            bad = [i + 1 for i, v in enumerate(vals) if not (math.isfinite(v) and abs(v) <= protocol.F32_MAX)]
            problem = f"valve voltages of links {bad} are not finite: {vals} V"
        else:
            bad = [i + 1 for i, v in enumerate(vals) if abs(v) > limit]
            problem = f"valve voltages of links {bad} exceed ±{self.u_max_v} V: {vals} V"
        self.safe()
        raise ValueError(problem + "; enable=0 sent instead")

    def safe(self) -> None:
        """Close every valve: COMMAND enable=0, u = 0, sent ``safe_repeats`` times (one seq)."""
        if self._closed:
            return
        self._command(False, (0.0,) * 6, self.safe_repeats)
        self._stats["safe_sent"] += 1

    # ------------------------------------------------------------------ receiving
    def _recv(self):
        """One datagram without blocking → (memoryview, arrival clock s) or None when empty."""
        while True:
            try:
                if self._kernel_ts:
                    n, anc, _flags, _addr = self._sock.recvmsg_into([self._buf], self._anc)
                    arrival = None
                    for level, kind, data in anc:
                        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                            sec, nsec = _TIMESPEC.unpack_from(data)
                            arrival = sec + nsec * 1e-9
                    if arrival is None:
                        arrival = time.time()
                else:
                    n = self._sock.recv_into(self._buf)
                    arrival = time.time()
            except (BlockingIOError, InterruptedError):
                return None
            except ConnectionRefusedError:
                self._stats["refused"] += 1
                continue
            return memoryview(self._buf)[:n], arrival

    def _ingest(self, data, arrival: float):
        """Validate one datagram; returns (SensorMsg, delay s) when it is a new frame, else None."""
        try:
            msg = protocol.decode(data)
        except ProtocolError as exc:
            self._stats["rejected"] += 1
            self._rejected_by_reason[exc.reason] += 1
            log.debug("rejected datagram: %s", exc)
            return None
        if not isinstance(msg, SensorMsg):
            self._stats["unexpected"] += 1
            return None
        if msg.boot_id != self._boot_id:
            if self._boot_id is not None:
                self._stats["resyncs"] += 1
                log.warning("I/O unit restarted (boot id %08x → %08x): sequence resynchronised",
                            self._boot_id, msg.boot_id)
            self._boot_id = msg.boot_id
            self._last_seq = None
            self._baseline = _DelayBaseline()
        if self._last_seq is not None:
            d = seq_diff(msg.seq, self._last_seq)
            if d <= 0:
                self._stats["duplicates" if d == 0 else "out_of_order"] += 1
                return None
            self._gap += d - 1
            self._stats["lost"] += d - 1
        self._last_seq = msg.seq
        self._stats["frames_received"] += 1
        delay = self._baseline.update(arrival, arrival - msg.timestamp_us * 1e-6)
        return msg, delay

    def read(self) -> SensorFrame:
        """The newest SENSOR frame not returned before, waiting at most ``timeout`` s.

        When no message went to the unit since the previous read (no write), a HELLO is sent
        first: it keeps the unit's peer address fresh and, in lockstep, asks for a sample.
        Returns SensorFrame with lost = frames never received since the previous frame
        returned, late = transport delay beyond ``late_after``; on timeout valid=False with
        NaN values (lost = 0: the gap is reported by the next frame that arrives).
        """
        if self._closed:
            raise RuntimeError("UdpHardwareDriver is closed")
        if not self._sent_since_read:
            self._hello()
        self._sent_since_read = False
        deadline = time.monotonic() + self.timeout
        best = None
        while True:
            while (got := self._recv()) is not None:
                new = self._ingest(*got)
                if new is not None:
                    if best is not None:
                        self._stats["superseded"] += 1
                    best = new
            if best is not None:
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            self._poll.poll(remaining * 1000.0)
        if best is None:
            self._stats["timeouts"] += 1
            return SensorFrame(seq=self._returned_seq, timestamp=math.nan, lvdt_v=_NAN6.copy(),
                               gyro_v=_NAN3.copy(), lost=0, late=False, valid=False,
                               extra={"timeout": True})
        msg, delay = best
        lockstep = bool(msg.status & protocol.LOCKSTEP)
        late = (not lockstep) and delay > self.late_after
        if late:
            self._stats["late"] += 1
        if not lockstep and delay > self._max_delay:
            self._max_delay = delay
        lost, self._gap = self._gap, 0
        self._returned_seq = msg.seq
        self._last_status = msg.status
        self._last_msg = msg
        self._stats["frames_returned"] += 1
        return SensorFrame(
            seq=msg.seq, timestamp=msg.timestamp_us * 1e-6,
            lvdt_v=np.array(msg.lvdt_v), gyro_v=np.array(msg.gyro_v),
            lost=lost, late=late, valid=True,
            extra={"status": msg.status, "cmd_ack": msg.cmd_ack, "delay_s": delay,
                   "watchdog_tripped": bool(msg.status & protocol.WATCHDOG_TRIPPED),
                   "valves_enabled": bool(msg.status & protocol.VALVES_ENABLED),
                   "io_rejected": msg.rx_rejected, "io_watchdog_trips": msg.watchdog_trips})

    @property
    def paces_cycle(self) -> bool:
        """True when the I/O unit's clock sets the control cycle (free-running unit): the loop
        then starts a cycle when a frame arrives instead of on deadlines of its own, so the two
        clocks never drift out of phase. False in lockstep, where the controller paces."""
        st = self._last_status
        return st is None or not (st & protocol.LOCKSTEP)

    # ------------------------------------------------------------------ the rest
    def stats(self) -> dict:
        """Counters since construction (see the keys' comments in the source), plus the I/O
        unit's own view from the last frame returned and the largest transport delay, s."""
        out = dict(self._stats)
        out["rejected_by_reason"] = {k: v for k, v in self._rejected_by_reason.items() if v}
        out["max_delay_s"] = self._max_delay
        out["kernel_timestamps"] = self._kernel_ts
        m = self._last_msg
        out["io_status"] = [f.name for f in Status if m is not None and m.status & f]
        out["io_rejected"] = m.rx_rejected if m is not None else 0
        out["io_watchdog_trips"] = m.watchdog_trips if m is not None else 0
        out["last_seq"] = self._last_seq
        return out

    def close(self) -> None:
        """Make the valves safe, then close the socket (idempotent)."""
        if self._closed:
            return
        try:
            self.safe()
        finally:
            self._closed = True
            try:
                self._poll.unregister(self._sock)
            except (KeyError, ValueError):
                pass
            self._sock.close()

    def __enter__(self) -> "UdpHardwareDriver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
