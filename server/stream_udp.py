"""UDP pose stream for `serve --stream-udp PORT`: one text datagram per target, as motion-cueing
software (FlyPT Mover, SimTools) sends them, in the format of the [stream] table.

A thread reads the socket and hands each parsed target to ``on_target(pose_cm_rad, source)``
(the loop's ``stream_target``); the loop follows it only while an operator has started
streaming (POST /api/stream/start, with the token) and only inside the on-line envelope. The
datagrams carry no authentication (motion-cueing software has none): the socket binds the
console's own address (loopback by default), and the first source of a stream is the only one
taken until the stream stops. Garbled datagrams and targets outside streaming are counted and
logged, throttled, never raised.
"""
from __future__ import annotations

import logging
import math
import socket
import threading
import time
from typing import Callable

import numpy as np

from control_core.loop import StateError
from control_core.modes import pose_from_config
from control_core.stream_format import MAX_DATAGRAM_BYTES, StreamFormat, StreamFormatError

log = logging.getLogger(__name__)

__all__ = ["UdpPoseStream"]


class UdpPoseStream:
    """Listens on (host, port) for pose datagrams; counts received, garbled and refused ones."""

    def __init__(self, host: str, port: int, fmt: StreamFormat,
                 on_target: Callable[[np.ndarray, str], dict], on_dropped: Callable[[int], None]):
        self.fmt = fmt
        self.on_target = on_target
        self.on_dropped = on_dropped
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.address = self.sock.getsockname()
        self.counts = {"received": 0, "garbled": 0, "refused": 0, "followed": 0, "limited": 0}
        self._last_log: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stream-udp", daemon=True)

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
        while not self._stop.is_set():
            try:
                data, (addr, port) = self.sock.recvfrom(MAX_DATAGRAM_BYTES + 1)
            except socket.timeout:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            self.counts["received"] += 1
            self.handle(data, f"udp:{addr}:{port}")

    def handle(self, data: bytes, source: str) -> None:
        """One datagram from ``source``."""
        try:
            pose = self.fmt.parse(data)
        except StreamFormatError as exc:
            self.counts["garbled"] += 1
            self._call_dropped()
            self._throttled("garbled", "pose stream: datagram from %s refused: %s", source, exc)
            return
        try:
            answer = self.on_target(pose_from_config(pose), source)
        except StateError as exc:
            self.counts["refused"] += 1
            self._throttled("refused", "pose stream: target from %s not taken: %s", source, exc)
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
