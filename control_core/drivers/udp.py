"""The hardware driver: the platform's I/O unit over UDP (protocol in ``docs/PROTOCOL.md``).

``UdpHardwareDriver("udp://host:port", key=...)`` implements
:class:`~control_core.drivers.base.Driver`: ``read()`` returns the newest SENSOR frame (volts, as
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
import os
import secrets
import select
import socket
import stat
import struct
import sys
import threading
import time
from collections import deque
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from ..errors import ConfigError
from . import protocol
from .base import Driver, SensorFrame
from .protocol import FrameType, LinkEvents, ProtocolError, SensorMsg, Status, WelcomeMsg

log = logging.getLogger(__name__)

__all__ = ["KEY_ENV", "DEFAULT_KEY_FILE", "read_key_file", "key_file_path", "link_key", "create_key_file",
           "parse_udp_url", "UdpHardwareDriver"]

KEY_ENV = "STEWART_IO_KEY"
DEFAULT_KEY_FILE = "~/.config/stewart-console/io.key"

# Kernel receive timestamps (struct timespec, CLOCK_REALTIME) tell when a datagram reached the
# socket, not when the loop got round to reading it; without them a frame that waited in the
# queue while the loop was computing would look late. Linux's SO_TIMESTAMPNS is 35 on the
# generic ABI; Python's socket module does not export it.
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_TIMESPEC = struct.Struct("@ll")
_NAN6 = np.full(6, np.nan)
_NAN3 = np.full(3, np.nan)
_HELLO_MIN_INTERVAL_S = 0.05   # a lost link is probed with a HELLO at most this often
_STANDBY_TTL_S = 1.5           # a probe's WELCOME is usable this long (the unit forgets it after 2 s)
_SENT_WINDOW = 256             # commands remembered for the acknowledgement check


# ---------------------------------------------------------------------- the key

def read_key_file(path: str | os.PathLike) -> bytes:
    """The key in a file (text, surrounding whitespace stripped). ConfigError when the file is
    missing, empty, too short, or readable or writable by anyone but its owner. The message
    names the file, never the key."""
    p = Path(path).expanduser()
    try:
        st = p.stat()
        text = p.read_text()
    except FileNotFoundError:
        raise ConfigError(f"I/O link key file {p} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"I/O link key file {p} cannot be read: {exc.strerror}") from None
    if os.name == "posix" and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"I/O link key file {p} is accessible by other users "
                          f"(mode {stat.S_IMODE(st.st_mode):04o}): chmod 600 {p}")
    key = text.strip().encode()
    if len(key) < protocol.MIN_KEY_BYTES:
        raise ConfigError(f"I/O link key file {p} holds {len(key)} bytes; at least "
                          f"{protocol.MIN_KEY_BYTES} are needed")
    return key


def key_file_path(cfg) -> Path:
    """The key file of the configuration: ``hardware.udp.key_file`` or the default."""
    return Path(cfg.hardware.udp.key_file or DEFAULT_KEY_FILE).expanduser()


def link_key(cfg, environ=None) -> bytes:
    """The shared key of the I/O link: the environment variable STEWART_IO_KEY, else
    ``hardware.udp.key``, else the file ``hardware.udp.key_file`` (default
    ~/.config/stewart-console/io.key). ConfigError when none is set or the one found is unusable."""
    env = os.environ if environ is None else environ
    value = env.get(KEY_ENV, "")
    if value:
        key = value.encode()
        if len(key) < protocol.MIN_KEY_BYTES:
            raise ConfigError(f"{KEY_ENV} holds {len(key)} bytes; at least {protocol.MIN_KEY_BYTES} are needed")
        return key
    if cfg.hardware.udp.key is not None:
        return cfg.hardware.udp.key.get_secret_value().encode()
    path = key_file_path(cfg)
    if cfg.hardware.udp.key_file is None and not path.exists():
        raise ConfigError(f"no I/O link key: set {KEY_ENV}, [hardware.udp] key or key_file, or create "
                          f"{path} (mode 0600; `stewart-console emulator` creates one for the emulator)")
    return read_key_file(path)


def create_key_file(path: str | os.PathLike) -> Path:
    """Write a new random key (64 hex digits) to ``path``, readable by its owner only (0600; the
    directory is created 0700). Refuses to overwrite (FileExistsError). Returns the path."""
    p = Path(path).expanduser()
    p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return p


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

    @property
    def offset(self) -> float:
        """The smallest (arrival − t_io) in the window, s (inf before the first frame)."""
        return min(self._prev, self._cur)


#: The driver's counters (:meth:`UdpHardwareDriver.stats`), each with its meaning.
_DRIVER_COUNTERS = {
    "frames_received": "valid new SENSOR frames",
    "frames_returned": "returned by read()",
    "lost": "sequence gaps: frames never received",
    "late": "returned frames whose transport delay exceeded late_after",
    "out_of_order": "older than the newest received: discarded",
    "duplicates": "same seq as the newest received: discarded",
    "superseded": "received but a newer one arrived before read(): skipped",
    "timeouts": "read() with no new frame in time",
    "rejected": "datagrams refused (all reasons, see rejected_by_reason)",
    "previous_session": "authentic frames of the session before a new handshake: dropped",
    "sessions": "sessions established (handshakes completed)",
    "resyncs": "sessions with a unit of another boot id (the unit restarted)",
    "faults": "frames returned with a fault",
    "commands_sent": "COMMAND frames sent",
    "polls_sent": "POLL frames sent",
    "hellos_sent": "HELLO frames sent",
    "safe_sent": "enable=0 COMMAND copies sent by safe()",
    "send_errors": "datagrams the socket did not take",
}


class _Session:
    __slots__ = ("keys", "boot_id", "lockstep", "started")

    def __init__(self, keys: protocol.SessionKeys, boot_id: int, lockstep: bool, started: float):
        self.keys = keys
        self.boot_id = boot_id
        self.lockstep = lockstep
        self.started = started


class UdpHardwareDriver(Driver):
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
        self._open_socket(bind)
        self._send_lock = threading.Lock()
        self._closed = False
        self._events = LinkEvents(log, "I/O link (controller)")
        self._init_session_state()
        self._init_stream_state()
        self._stats = dict.fromkeys(_DRIVER_COUNTERS, 0)
        self._rejected_by_reason = {r: 0 for r in ProtocolError.REASONS + ("foreign", "replay", "no_session")}
        self._faults_by_kind: dict[str, int] = {}
        self._max_delay = 0.0
        self._hello()

    def _set_limits(self, timeout, late_after, u_max_v, safe_repeats, max_unacked, connect_timeout) -> None:
        """Validate and keep the link's time limits and ranges (ValueError naming the bad one)."""
        period = self.period
        self.timeout = period if timeout is None else float(timeout)
        self.late_after = 0.5 * period if late_after is None else float(late_after)
        self.connect_timeout = float(connect_timeout)
        if not (math.isfinite(self.timeout) and self.timeout >= 0):
            raise ValueError(f"timeout = {timeout!r} s must be a finite number >= 0")
        if not (math.isfinite(self.late_after) and self.late_after > 0):
            raise ValueError(f"late_after = {late_after!r} s must be a finite number > 0")
        if not (math.isfinite(self.connect_timeout) and self.connect_timeout >= 0):
            raise ValueError(f"connect_timeout = {connect_timeout!r} s must be a finite number >= 0")
        if u_max_v is not None and not (math.isfinite(u_max_v) and u_max_v > 0):
            raise ValueError(f"u_max_v = {u_max_v!r} V must be a finite number > 0")
        if safe_repeats < 1:
            raise ValueError(f"safe_repeats = {safe_repeats} must be >= 1")
        if max_unacked < 1:
            raise ValueError(f"max_unacked = {max_unacked} must be >= 1")
        self.u_max_v = u_max_v
        self._limit = protocol.F32_MAX if u_max_v is None else float(u_max_v)
        self.safe_repeats = int(safe_repeats)
        self.max_unacked = int(max_unacked)

    def _open_socket(self, bind: tuple[str, int] | None) -> None:
        """The unconnected, non-blocking UDP socket (kernel receive timestamps where available)."""
        family = socket.AF_INET6 if ":" in self.address[0] else socket.AF_INET
        infos = socket.getaddrinfo(self.address[0], self.address[1], family, socket.SOCK_DGRAM)
        self._peer = infos[0][4][:2]
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            # Not connect()ed: a datagram from any other source reaches us, so it can be counted
            # (foreign) before it is dropped.
            self._sock.bind(bind if bind is not None else ("::" if family == socket.AF_INET6 else "0.0.0.0", 0))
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

    def _init_session_state(self) -> None:
        """No handshake yet, no session, no command sent."""
        self._nonce: bytes | None = None        # nonce of the HELLO awaiting its WELCOME
        self._hello_at = -math.inf
        self._session: _Session | None = None
        self._retired: protocol.SessionKeys | None = None   # keys of the session before this one
        self._standby: tuple[WelcomeMsg, float] | None = None   # a probe's answer, not used yet
        self._boot_id: int | None = None        # boot id of the unit of the first session
        self._pending_fault: str | None = None
        self._tx_seq = 0                        # COMMAND/POLL seq of this session
        self._sent: deque = deque(maxlen=_SENT_WINDOW)   # (seq, enable, driving) of this session
        self._sent_by_seq: dict[int, tuple[bool, bool]] = {}
        self._driving = False                   # the last COMMAND had enable=1 and a non-zero valve
        self._sent_since_read = False

    def _init_stream_state(self) -> None:
        """No sensor frame received yet."""
        self._last_seq: int | None = None       # newest sensor seq received (this boot)
        self._last_t_io: float | None = None    # its I/O unit timestamp, s
        self._returned_seq = 0                  # seq of the last frame read() returned
        self._gap = 0                           # frames never received since the last return
        self._missed = 0                        # timeouts since the last frame received
        self._baseline = _DelayBaseline()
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
    def _send(self, data: bytes) -> bool:
        try:
            self._sock.sendto(data, self._peer)
            return True
        except (BlockingIOError, ConnectionRefusedError, InterruptedError, OSError):
            # A full send buffer or a pending ICMP error: this datagram is lost, as on a wire.
            self._stats["send_errors"] += 1
            return False

    def _hello(self) -> None:
        """Start a handshake with a fresh nonce (the current session, if any, stays in use until
        its WELCOME is accepted)."""
        with self._send_lock:
            self._nonce = os.urandom(protocol.NONCE_SIZE)
            self._hello_at = time.monotonic()
            if self._send(protocol.encode_hello(self._hs_key, self._nonce)):
                self._stats["hellos_sent"] += 1
            self._sent_since_read = True

    def _poll_unit(self) -> None:
        with self._send_lock:
            s = self._session
            if s is None:
                return
            self._tx_seq += 1
            if self._send(protocol.encode_poll(s.keys.command, self._tx_seq, self._last_seq or 0)):
                self._stats["polls_sent"] += 1
            self._sent_since_read = True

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
            if len(self._sent) == self._sent.maxlen:
                self._sent_by_seq.pop(self._sent[0], None)
            self._sent.append(seq)
            self._sent_by_seq[seq] = (bool(enable), driving)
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
        """One datagram without blocking → (memoryview, source address, arrival clock s) or None."""
        while True:
            try:
                if self._kernel_ts:
                    n, anc, _flags, addr = self._sock.recvmsg_into([self._buf], self._anc)
                    arrival = None
                    for level, kind, data in anc:
                        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                            sec, nsec = _TIMESPEC.unpack_from(data)
                            arrival = sec + nsec * 1e-9
                    if arrival is None:
                        arrival = time.time()
                else:
                    n, addr = self._sock.recvfrom_into(self._buf)
                    arrival = time.time()
            except (BlockingIOError, InterruptedError):
                return None
            except ConnectionRefusedError:
                continue
            return memoryview(self._buf)[:n], addr, arrival

    def _reject(self, reason: str, message: str) -> None:
        self._stats["rejected"] += 1
        self._rejected_by_reason[reason] += 1
        kind = {"mac": "bad_mac", "foreign": "foreign", "replay": "replayed",
                "no_session": "no_session"}.get(reason, "malformed")
        self._events.note(kind, message)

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
                    self._rejected_by_reason["replay"] += 1
                    self._events.note("replayed", f"SENSOR frame #{msg.seq} older than #{self._last_seq} "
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

    def _welcome(self, data) -> None:
        try:
            msg = protocol.decode(data, self._hs_key, FrameType.WELCOME)
        except ProtocolError as exc:
            self._reject(exc.reason, f"WELCOME refused: {exc}" + (" (forged?)" if exc.reason == "mac" else ""))
            return
        assert isinstance(msg, WelcomeMsg)
        if self._nonce is None or msg.client_nonce != self._nonce:
            self._reject("replay", "WELCOME for a HELLO this driver is not waiting for (replayed or late): dropped")
            return
        self._nonce = None
        old = self._session
        if old is not None and msg.boot_id == old.boot_id:
            # The answer to a probe, from the same unit: it may still have our session (a frame was
            # merely lost). Keep the session; switch only if its frames still do not come.
            self._standby = (msg, time.monotonic())
            return
        self._establish(msg)

    def _establish(self, msg: WelcomeMsg) -> None:
        keys = protocol.derive_session(self._key, msg.client_nonce, msg.unit_nonce, msg.boot_id)
        with self._send_lock:
            self._retired = None if self._session is None else self._session.keys
            self._session = _Session(keys, msg.boot_id, bool(msg.status & protocol.LOCKSTEP), time.monotonic())
            self._tx_seq = 0
            self._sent.clear()
            self._sent_by_seq.clear()
        self._stats["sessions"] += 1
        if self._boot_id is None:
            self._boot_id = msg.boot_id
        elif msg.boot_id != self._boot_id:
            self._stats["resyncs"] += 1
            self._pending_fault = (f"I/O unit restarted (boot id {self._boot_id:08x} → {msg.boot_id:08x}): "
                                   "its outputs and sequence were reset")
            log.warning("I/O link: %s", self._pending_fault)
            self._boot_id = msg.boot_id
            self._last_seq = None
            self._last_t_io = None
            self._trips_seen = None
            self._baseline = _DelayBaseline()
        log.info("I/O link: session %d with the unit at %s:%d (boot id %08x%s)", self._stats["sessions"],
                 self._peer[0], self._peer[1], msg.boot_id, ", lockstep" if self._session.lockstep else "")
        self._poll_unit()   # proves the session to the unit (it then sends SENSOR frames here)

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
            self._poll.poll(remaining * 1000.0)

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
        if not lockstep and delay > self._max_delay:
            self._max_delay = delay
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

    def _note_fault(self, kind: str) -> None:
        self._faults_by_kind[kind] = self._faults_by_kind.get(kind, 0) + 1

    def _check_unit(self, msg: SensorMsg) -> str | None:
        """The unit's acknowledgement and alarms against what this driver sent: a fault or None."""
        status = msg.status
        trips_before, self._trips_seen = self._trips_seen, msg.watchdog_trips
        tripped = bool(status & protocol.WATCHDOG_TRIPPED) or (
            trips_before is not None and msg.watchdog_trips != trips_before)
        # In lockstep the plant moves only on commands, so a trip while the controller paused
        # changed nothing physically (the next command both re-enables and advances).
        if tripped and self._driving and not status & protocol.LOCKSTEP:
            self._note_fault("watchdog")
            return (f"I/O unit watchdog tripped while the valves were driven (no command reached it in "
                    f"its watchdog time; {msg.watchdog_trips} trips since its boot)")
        ack = msg.cmd_ack
        with self._send_lock:
            last = self._sent[-1] if self._sent else 0
            acked = self._sent_by_seq.get(ack)
            if ack == 0:
                lag = len(self._sent)
            elif acked is not None or (self._sent and ack < self._sent[0]):
                lag = sum(1 for s in self._sent if s > ack)
            else:
                lag = None
        if ack != 0 and acked is None and not (self._sent and ack < self._sent[0]):
            self._note_fault("ack_mismatch")
            return (f"I/O unit acknowledges command #{ack}, which this console did not send in this "
                    f"session (last sent #{last})")
        if lag is not None and lag > self.max_unacked:
            self._note_fault("ack_lag")
            return (f"I/O unit has not applied the last {lag} commands (acknowledges #{ack}, last sent "
                    f"#{last}; at most {self.max_unacked} may be pending)")
        if acked is not None and acked[0] and acked[1] and self._driving and not status & protocol.VALVES_ENABLED:
            self._note_fault("valves_disabled")
            return (f"I/O unit reports its valves disabled although command #{ack} enabled them "
                    "(unit interlock or fault)")
        return None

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
        out = dict(self._stats)
        out["rejected_by_reason"] = {k: v for k, v in self._rejected_by_reason.items() if v}
        out["max_delay_s"] = self._max_delay
        out["kernel_timestamps"] = self._kernel_ts
        m = self._last_msg
        out["io_status"] = [f.name for f in Status if m is not None and m.status & f]
        out["io_rejected"] = m.rx_rejected if m is not None else 0
        out["io_watchdog_trips"] = m.watchdog_trips if m is not None else 0
        out["last_seq"] = self._last_seq
        out["boot_id"] = self._boot_id
        return out

    def link_stats(self) -> dict:
        """The link's security and health counters: datagrams refused by kind (``bad_mac``,
        ``foreign`` source, ``replayed``, ``malformed``, ``no_session``), ``lost``, ``late``,
        ``duplicates``, ``timeouts``, ``sessions``, ``unit_restarts``, faults by kind
        (``unit_restart``, ``watchdog``, ``ack_mismatch``, ``ack_lag``, ``valves_disabled``), and
        the unit's own counts from its last frame (``io_rejected``, ``io_watchdog_trips``)."""
        st = self._stats
        r = self._rejected_by_reason
        m = self._last_msg
        return {
            "bad_mac": r["mac"], "foreign": r["foreign"], "replayed": r["replay"],
            "no_session": r["no_session"],
            "malformed": sum(v for k, v in r.items() if k not in ("mac", "foreign", "replay", "no_session")),
            "lost": st["lost"], "late": st["late"], "duplicates": st["duplicates"],
            "out_of_order": st["out_of_order"], "timeouts": st["timeouts"],
            "sessions": st["sessions"], "unit_restarts": st["resyncs"],
            "faults": dict(self._faults_by_kind),
            "io_rejected": m.rx_rejected if m is not None else 0,
            "io_watchdog_trips": m.watchdog_trips if m is not None else 0,
        }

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
