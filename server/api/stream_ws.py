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

:class:`StreamForwarder` hands the websocket's targets to the loop from a thread of its own, as
the UDP listener does: the websocket's handler only reads, stamps (its arrival time) and queues
each target, so a target's arrival time is when it was read, never when the loop had answered the
one before it, and the event loop never waits for the loop's command pipe.
"""
from __future__ import annotations

import itertools
import logging
import queue
import threading
from typing import Callable

import numpy as np

__all__ = ["WS_SOURCE", "StreamGate", "StreamForwarder", "FORWARD_QUEUE", "next_session_id"]

log = logging.getLogger(__name__)

#: Targets waiting for the loop at most (about a second of a 60 Hz stream); one more is dropped
#: and counted (the loop's ``dropped``), and its sender told.
FORWARD_QUEUE = 64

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


class StreamForwarder:
    """Websocket targets to the loop, in their order, from one thread (started with the first).

    ``stream_target(pose, source, arrived)`` is the loop's command (``LoopHandle.stream_target``;
    StateError when the loop does not take it), ``stream_dropped(count)`` its count of targets
    dropped. :meth:`submit` never blocks: a target with ``FORWARD_QUEUE`` others waiting is
    dropped (counted), and ``reply`` says so; ``reply(message)`` is called, from the forwarder's
    thread, with ``{"followed": false, "reason": str}`` for each target the loop did not follow."""

    def __init__(self, stream_target: Callable[..., dict], stream_dropped: Callable[[int], None],
                 capacity: int = FORWARD_QUEUE) -> None:
        self._target, self._dropped = stream_target, stream_dropped
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._overflow = 0          # dropped for a full queue, not yet reported to the loop
        self.forwarded = 0

    def submit(self, pose: np.ndarray, source: str, arrived: float, reply: Callable[[dict], None]) -> bool:
        """Queue one target (cm, rad) read at ``arrived`` (time.monotonic() s); False when dropped."""
        self._started()
        try:
            self._queue.put_nowait((pose, source, arrived, reply))
            return True
        except queue.Full:
            with self._lock:
                self._overflow += 1
            reply({"followed": False, "reason": f"the console is behind: {self._queue.maxsize} targets are "
                                                "waiting for the loop; this one is dropped"})
            return False

    def stop(self, timeout: float = 2.0) -> None:
        """End the thread (after the targets already queued)."""
        with self._lock:
            thread, self._thread = self._thread, None
        if thread is not None:
            self._queue.put(None)
            thread.join(timeout)

    def _started(self) -> None:
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="stream-ws-forwarder", daemon=True)
                self._thread.start()

    def _run(self) -> None:
        from control_core.runtime.loop import StateError

        while True:
            item = self._queue.get()
            if item is None:
                return
            pose, source, arrived, reply = item
            with self._lock:
                overflow, self._overflow = self._overflow, 0
            try:
                if overflow:
                    self._dropped(overflow)
                answer = self._target(pose, source, arrived)
            except StateError as exc:
                reply({"followed": False, "reason": str(exc)})
                continue
            except Exception as exc:   # a loop that is down: the sender is told, the forwarder goes on
                log.warning("stream target not forwarded: %s", exc)
                reply({"followed": False, "reason": f"the loop did not take the target: {exc}"})
                continue
            self.forwarded += 1
            if not answer.get("followed"):
                reply({"followed": False, "reason": answer.get("reason")})
