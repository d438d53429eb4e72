"""The emulated I/O unit's sessions (docs/PROTOCOL.md): the HELLOs it answers (nonces seen
before are replays), the handshakes pending until their controller proves them with a first
POLL or COMMAND, the session it is bound to (a takeover while its controller drives is refused),
the finished sessions whose frames are recognised as replays, and the freshness of each frame."""
from __future__ import annotations

import logging
import os
from collections import OrderedDict, deque

from . import protocol
from .protocol import CommandMsg, FrameType, HelloMsg, ProtocolError, WelcomeMsg

log = logging.getLogger("control_core.hardware.udp.emulator")

__all__ = ["UnitSession", "UnitSessions", "PENDING_MAX", "PENDING_TTL_S", "RETIRED_KEPT", "NONCES_KEPT"]

PENDING_MAX = 8      # handshakes awaiting their first POLL/COMMAND, one per source address
PENDING_TTL_S = 2.0  # a handshake not completed within this is forgotten
RETIRED_KEPT = 8     # finished sessions whose frames are recognised (as replays) rather than as forgeries
NONCES_KEPT = 4096   # HELLO nonces remembered (a HELLO with a nonce seen before is a replay)


class UnitSession:
    __slots__ = ("addr", "keys", "last_rx_seq", "cmd_ack", "created")

    def __init__(self, addr, keys: protocol.SessionKeys, created: float):
        self.addr = addr
        self.keys = keys
        self.last_rx_seq = 0   # newest COMMAND/POLL seq accepted
        self.cmd_ack = 0       # seq of the last COMMAND applied
        self.created = created


class UnitSessions:
    """The session part of :class:`~control_core.hardware.udp.emulator.Emulator`. Relies on the
    emulator's ``_session``, ``_pending``, ``_retired``, ``_nonces``, ``_nonce_set``, ``_key``,
    ``_hs_key``, ``boot_id``, ``platform``, ``_send``, ``_count`` and ``_reject``."""

    def _init_sessions(self) -> None:
        """No session, no handshake pending, no nonce seen."""
        self._session: UnitSession | None = None
        self._pending: OrderedDict = OrderedDict()
        self._retired: deque = deque(maxlen=RETIRED_KEPT)   # finished sessions, newest last
        self._nonces: deque = deque(maxlen=NONCES_KEPT)
        self._nonce_set: set[bytes] = set()

    def _bound_and_driven(self) -> bool:
        """True while the current session's controller drives the unit (armed, watchdog fed)."""
        return self._session is not None and self.platform.armed and not self.platform.tripped

    def _authenticate(self, data, addr, kind: FrameType) -> UnitSession | None:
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

    def _take_session(self, sess: UnitSession, addr) -> bool:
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

    def _fresh(self, msg, sess: UnitSession, kind: FrameType) -> bool:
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
        for a in [a for a, p in self._pending.items() if now - p.created > PENDING_TTL_S]:
            del self._pending[a]
        unit_nonce = os.urandom(protocol.NONCE_SIZE)
        keys = protocol.derive_session(self._key, msg.nonce, unit_nonce, self.boot_id)
        self._pending.pop(addr, None)
        self._pending[addr] = UnitSession(addr, keys, now)
        while len(self._pending) > PENDING_MAX:
            self._pending.popitem(last=False)
        self._count("hellos")
        self._send(protocol.encode_welcome(self._hs_key, WelcomeMsg(msg.nonce, unit_nonce, self.boot_id,
                                                                     self.status)), addr)

    def _promote(self, sess: UnitSession) -> None:
        """A controller proved its handshake: its session becomes the unit's (SENSOR frames go
        there, its commands are taken)."""
        del self._pending[sess.addr]
        old = self._session
        if old is not None:
            self._retired.append(old)
        self._session = sess
        self._count("sessions")
        log.info("I/O unit: session with %s:%d", sess.addr[0], sess.addr[1])

    def _end_silent_session(self, now: float) -> None:
        sess = self._session
        if sess is not None and now - self._peer_seen > self.peer_timeout_s:
            log.info("I/O unit: controller %s:%d silent for %.1f s: session ended, SENSOR frames stop",
                     sess.addr[0], sess.addr[1], self.peer_timeout_s)
            self._retired.append(sess)
            self._session = None

