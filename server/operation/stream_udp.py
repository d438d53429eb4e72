"""UDP pose stream for `serve --stream-udp PORT`: one text datagram per target, as motion-cueing
software (FlyPT Mover, SimTools) sends them, in the format of the [stream] table.

A thread reads the socket and hands each parsed target to ``on_target(pose_cm_rad, source,
arrived)`` (the loop's ``stream_target``; ``arrived``: ``time.monotonic()`` when the datagram was
read, for the console's stream latency); the loop follows it only while an operator has started
streaming (POST /api/stream/start, with the token) and only inside the on-line envelope. The
datagrams carry no authentication (motion-cueing software has none): the socket binds the
console's own address (loopback by default), and a stream follows one sender only:

- the one named by ``POST /api/stream/start {"source": "udp:HOST:PORT"}`` (or by ``POST
  /api/stream/source/accept``), else the first sender after the start (or after an accept
  without a source);
- every other datagram is dropped here, in the listener, by its sender's address before it is
  parsed: counted (``counts["foreign"]``), reported to the loop's ``dropped`` count at most
  every ``DROPPED_REPORT_S`` in one call, never a target, never a call per datagram. While no
  stream is active nothing reaches the loop either (``counts["inactive"]``).

Garbled datagrams from the followed sender are counted and logged, throttled, never raised.
"""
from __future__ import annotations

import logging
import math
import socket
import threading
import time
from typing import Callable

import numpy as np

from control_core.runtime.loop import StateError
from control_core.runtime.modes import parse_udp_source
from control_core.model.pose import pose_from_api
from control_core.planning.stream_format import MAX_DATAGRAM_BYTES, StreamFormat, StreamFormatError

log = logging.getLogger(__name__)

__all__ = ["UdpPoseStream", "DROPPED_REPORT_S", "RECEIVE_BUFFER_BYTES"]

#: Datagrams dropped in the listener are reported to the loop at most this often, s.
DROPPED_REPORT_S = 0.2
#: The socket's receive buffer asked for, bytes (the kernel may cap it): room for a burst.
RECEIVE_BUFFER_BYTES = 1 << 20
#: Not a sender's address: the stream is bound to a source that is not a UDP sender (a websocket).
_ELSEWHERE = ("", -1)


class UdpPoseStream:
    """Listens on (host, port) for pose datagrams; follows one sender; counts the rest."""

    def __init__(self, host: str, port: int, fmt: StreamFormat,
                 on_target: Callable[[np.ndarray, str, float | None], dict], on_dropped: Callable[[int], None],
                 streaming: Callable[[], bool] | None = None):
        self.fmt = fmt
        self.on_target = on_target
        self.on_dropped = on_dropped
        self.streaming = streaming if streaming is not None else (lambda: True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        except OSError:
            pass
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.address = self.sock.getsockname()
        self.counts = {"received": 0, "garbled": 0, "refused": 0, "followed": 0, "limited": 0, "foreign": 0,
                       "inactive": 0}
        self._last_log: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stream-udp", daemon=True)
        # What the listener follows: not active (nothing passes), or active with a sender bound
        # (None until the first one arrives). One tuple, replaced whole (read without a lock).
        self._follow: tuple[bool, tuple[str, int] | None] = (False, None)
        self._unreported = 0
        self._reported_at = 0.0

    # ------------------------------------------------------------------ what to follow
    def follow(self, source: str | None) -> None:
        """A stream started or its source accepted: follow ``source`` ("udp:HOST:PORT"; a "ws:"
        source: no UDP sender), or with None the first sender from now on."""
        if source is None:
            self._follow = (True, None)
        elif source.startswith("udp:"):
            self._follow = (True, parse_udp_source(source))
        else:
            self._follow = (True, _ELSEWHERE)

    def idle(self) -> None:
        """No stream: every datagram is dropped here."""
        self._follow = (False, None)

    @property
    def source(self) -> str | None:
        active, bound = self._follow
        return f"udp:{bound[0]}:{bound[1]}" if active and bound not in (None, _ELSEWHERE) else None

    def start(self) -> None:
        self._thread.start()
        log.info("pose stream listening on udp://%s:%d", *self.address)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _throttled(self, kind: str, message: str, *args) -> None:
        now = time.monotonic()
        if now - self._last_log.get(kind, -math.inf) >= 5.0:
            self._last_log[kind] = now
            log.warning(message + " (%d so far)", *args, self.counts[kind])

    def _run(self) -> None:
        counts = self.counts
        while not self._stop.is_set():
            try:
                data, sender = self.sock.recvfrom(MAX_DATAGRAM_BYTES + 1)
                arrived = time.monotonic()
            except socket.timeout:
                self._report_dropped(force=True)
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            counts["received"] += 1
            active, bound = self._follow
            if not active:
                counts["inactive"] += 1
                continue
            if bound is None:
                # The first sender of the stream: bound here and, with its first target, in the loop.
                self._follow = (True, sender[:2])
            elif sender[:2] != bound:
                counts["foreign"] += 1
                self._unreported += 1
                self._report_dropped()
                self._throttled("foreign", "pose stream: datagrams from udp:%s:%d dropped (following %s)",
                                sender[0], sender[1], self.source)
                continue
            self.handle(data, f"udp:{sender[0]}:{sender[1]}", arrived)
            self._report_dropped()

    def _report_dropped(self, force: bool = False) -> None:
        """The foreign datagrams since the last report, in one call to the loop, at most every DROPPED_REPORT_S."""
        if not self._unreported:
            return
        now = time.monotonic()
        if not force and now - self._reported_at < DROPPED_REPORT_S:
            return
        n, self._unreported, self._reported_at = self._unreported, 0, now
        try:
            self.on_dropped(n)
        except Exception:
            pass

    def handle(self, data: bytes, source: str, arrived: float | None = None) -> None:
        """One datagram from the followed ``source``, read at ``arrived`` (time.monotonic() s)."""
        try:
            pose = self.fmt.parse(data)
        except StreamFormatError as exc:
            self.counts["garbled"] += 1
            self._call_dropped()
            self._throttled("garbled", "pose stream: datagram from %s refused: %s", source, exc)
            return
        try:
            answer = self.on_target(pose_from_api(pose), source, arrived)
        except StateError as exc:
            self.counts["refused"] += 1
            self._throttled("refused", "pose stream: target from %s not taken: %s", source, exc)
            try:
                streaming = self.streaming()
            except Exception:
                streaming = False
            # Not streaming any more (stopped, lost, halted): nothing passes until the next start.
            # Streaming from another source (a websocket): no UDP sender is followed.
            self._follow = (True, _ELSEWHERE) if streaming else (False, None)
            return
        except Exception:  # a dead loop process or the like: counted, never the end of the listener
            self.counts["refused"] += 1
            self._throttled("refused", "pose stream: target from %s not taken (the loop did not answer)", source)
            return
        self.counts["followed" if answer.get("followed") else "limited"] += 1

    def _call_dropped(self) -> None:
        try:
            self.on_dropped(1)
        except Exception:
            pass
