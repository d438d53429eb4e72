"""The UDP driver's session with the I/O unit: the HELLO / WELCOME handshake (its own key
derived from the shared one), the session keys every later frame is authenticated with, the
POLL that proves the session, and a unit restart seen as a new boot id (docs/PROTOCOL.md)."""
from __future__ import annotations

import logging
import math
import os
import time

from . import protocol
from .protocol import FrameType, ProtocolError, WelcomeMsg
from .sequencing import CommandLedger
from .stats import DelayBaseline

log = logging.getLogger("control_core.hardware.udp")

__all__ = ["SessionHandshake"]


class _Session:
    __slots__ = ("keys", "boot_id", "lockstep", "started")

    def __init__(self, keys: protocol.SessionKeys, boot_id: int, lockstep: bool, started: float):
        self.keys = keys
        self.boot_id = boot_id
        self.lockstep = lockstep
        self.started = started


class SessionHandshake:
    """The session part of :class:`~control_core.hardware.udp.UdpHardwareDriver`: which session
    is in use, the handshake under way, the retired keys of the session before (frames in flight
    across a new handshake are recognised, not taken for forgeries) and a probe's answer kept in
    standby. Relies on the driver's ``_send``, ``_send_lock``, ``_stats`` and ``_reject``."""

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
        self._ledger = CommandLedger()          # the commands of this session, for the acks
        self._driving = False                   # the last COMMAND had enable=1 and a non-zero valve
        self._sent_since_read = False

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
            self._ledger.clear()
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
            self._baseline = DelayBaseline()
        log.info("I/O link: session %d with the unit at %s:%d (boot id %08x%s)", self._stats["sessions"],
                 self._peer[0], self._peer[1], msg.boot_id, ", lockstep" if self._session.lockstep else "")
        self._poll_unit()   # proves the session to the unit (it then sends SENSOR frames here)

