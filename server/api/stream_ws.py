"""The "ws" stream source: a stream that follows one authenticated websocket session only.

``POST /api/stream/start {"source": "ws"}`` binds the stream to the first ``WS /ws/stream``
session (one authenticated connection) that sends a target after the start. Until the stream
ends, every target of another websocket session and every UDP datagram is dropped here, at the
server's edge, before it reaches the loop: counted per reason (``other_session``, ``udp``) and
reported to the loop's ``dropped`` count, never a target. ``POST /api/stream/source/accept``
(without a ``udp:`` source) unbinds the session: the next session to send is bound (a client
that restarted). The bound session's user and the counts per reason are in the stream
telemetry (``motion.stream.session_user``, ``motion.stream.dropped_by``).

A stream without the "ws" source (a named UDP sender, or the first sender of any kind) is not
gated here: the loop and the UDP listener decide (server/operation/stream_udp.py).
"""
from __future__ import annotations

import itertools
import threading

__all__ = ["WS_SOURCE", "StreamGate", "next_session_id"]

#: The value of ``source`` that binds a stream to a websocket session.
WS_SOURCE = "ws"
#: Reasons a target is dropped by the gate.
REASONS = ("other_session", "udp")

_ids = itertools.count(1)


def next_session_id() -> int:
    """A number for one ``WS /ws/stream`` connection, unique in this process."""
    return next(_ids)


class StreamGate:
    """Which websocket session a "ws" stream follows, and what it dropped (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.active = False          # a "ws" stream is on
        self.bound: tuple[int, str] | None = None   # (session number, user name)
        self.dropped_by = dict.fromkeys(REASONS, 0)

    def start(self, source: str | None) -> None:
        """A stream started: gated (source "ws", a new binding and counts) or not (any other)."""
        with self._lock:
            self.active = source == WS_SOURCE
            self.bound = None
            self.dropped_by = dict.fromkeys(REASONS, 0)

    def accept(self, source: str | None) -> tuple[int, str] | None:
        """``stream/source/accept``: with a "ws" stream and no UDP source the next session to
        send is bound (the session given up is returned); a UDP source ends the gating."""
        with self._lock:
            previous = self.bound
            self.bound = None
            if source is not None and source.startswith("udp:"):
                self.active = False
            return previous

    def stop(self) -> None:
        with self._lock:
            self.active = False
            self.bound = None

    def admit(self, session: int, user: str) -> str | None:
        """A target of websocket session ``session`` (of ``user``): None when it may go to the loop,
        else why it is dropped (counted)."""
        with self._lock:
            if not self.active:
                return None
            if self.bound is None:
                self.bound = (session, user)
                return None
            if self.bound[0] == session:
                return None
            self.dropped_by["other_session"] += 1
            return (f"the stream follows another websocket session (of {self.bound[1]}); "
                    f"POST /api/stream/source/accept lets a restarted session take over")

    def udp_dropped(self, count: int) -> None:
        """Datagrams the UDP listener dropped: counted as ``udp`` while a "ws" stream is on."""
        with self._lock:
            if self.active:
                self.dropped_by["udp"] += count

    def status(self) -> dict | None:
        """What the stream telemetry adds while a "ws" stream is on: the bound session's user, the
        counts per reason; None otherwise."""
        with self._lock:
            if not self.active:
                return None
            return {"session_user": self.bound[1] if self.bound else None, "dropped_by": dict(self.dropped_by)}


def with_gate(snapshot: dict, gate: StreamGate) -> dict:
    """The loop's snapshot with the gate's ``session_user`` and ``dropped_by`` in its stream
    counts (a new dict when it changes anything; the snapshot itself is never modified)."""
    motion = snapshot.get("motion")
    stream = motion.get("stream") if motion else None
    extra = gate.status() if stream is not None else None
    if extra is None:
        return snapshot
    return {**snapshot, "motion": {**motion, "stream": {**stream, **extra}}}
