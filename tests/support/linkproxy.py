"""A loopback UDP proxy between the hardware driver and the I/O unit: a wire tap (every datagram
captured, for replay attacks) and a link impairment (lost, delayed, duplicated, reordered
datagrams at a given rate, seeded).

The driver talks to ``proxy.url``; the proxy forwards from one socket of its own to the unit (so
the unit sees the proxy's address as the controller's) and sends the unit's answers back to the
last address the driver spoke from.
"""
from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time

KINDS = ("loss", "delay", "duplicate", "reorder")


class LinkProxy:
    """Parameters: ``unit_port`` (the I/O unit on 127.0.0.1); ``kind`` one of KINDS or None;
    ``rate`` the probability per datagram; ``delay_s`` how long a delayed datagram is held;
    ``directions`` which ways to impair ("up": driver → unit, "down": unit → driver);
    ``drop`` an optional predicate(direction, data) → True to drop a datagram deterministically;
    ``thread_init`` called first in the proxy's thread (e.g. to ask for real-time priority)."""

    def __init__(self, unit_port: int, kind: str | None = None, rate: float = 0.0, delay_s: float = 0.025,
                 directions: tuple[str, ...] = ("up", "down"), seed: int = 1, drop=None, thread_init=None):
        if kind is not None and kind not in KINDS:
            raise ValueError(f"kind {kind!r} not in {KINDS}")
        self.unit = ("127.0.0.1", unit_port)
        self.kind, self.rate, self.delay_s, self.directions = kind, rate, delay_s, directions
        self.drop = drop
        self._thread_init = thread_init
        self._rng = random.Random(seed)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        for s in (self.front, self.back):
            s.setblocking(False)
        self.client = None
        self.captured: list[tuple[str, bytes]] = []
        self.impaired = {k: 0 for k in KINDS}
        self._held: dict[str, bytes | None] = {"up": None, "down": None}
        self._timers: list = []
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="link-proxy", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"udp://127.0.0.1:{self.front.getsockname()[1]}"

    @property
    def port(self) -> int:
        return self.front.getsockname()[1]

    @property
    def controller_address(self):
        """The address the unit sees for the controller (the proxy's back socket)."""
        return self.back.getsockname()

    def captured_of(self, direction: str, frame_type: int) -> list[bytes]:
        """Captured datagrams of one direction and frame type (header byte 5)."""
        return [d for way, d in list(self.captured) if way == direction and len(d) > 5 and d[5] == frame_type]

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.front.close()
        self.back.close()

    # ------------------------------------------------------------------
    def _out(self, direction: str, data: bytes) -> None:
        try:
            if direction == "up":
                self.back.sendto(data, self.unit)
            elif self.client is not None:
                self.front.sendto(data, self.client)
        except OSError:
            pass

    def _forward(self, direction: str, data: bytes, now: float) -> None:
        self.captured.append((direction, data))
        if self.drop is not None and self.drop(direction, data):
            return
        if self.kind is None or direction not in self.directions or self._rng.random() >= self.rate:
            self._out(direction, data)
            held, self._held[direction] = self._held[direction], None
            if held is not None:
                self._out(direction, held)   # reordered: the held datagram goes after this one
            return
        self.impaired[self.kind] += 1
        if self.kind == "loss":
            return
        if self.kind == "duplicate":
            self._out(direction, data)
            self._out(direction, data)
        elif self.kind == "delay":
            self._n += 1
            heapq.heappush(self._timers, (now + self.delay_s, self._n, direction, data))
        elif self.kind == "reorder":
            held, self._held[direction] = self._held[direction], data
            if held is not None:
                self._out(direction, held)

    def _run(self) -> None:
        if self._thread_init is not None:
            self._thread_init()
        poller = select.poll()
        poller.register(self.front, select.POLLIN)
        poller.register(self.back, select.POLLIN)
        while not self._stop.is_set():
            now = time.monotonic()
            wait = 20.0
            if self._timers:
                wait = max(0.0, min(wait, (self._timers[0][0] - now) * 1000.0))
            for fd, _ev in poller.poll(wait):
                sock, direction = (self.front, "up") if fd == self.front.fileno() else (self.back, "down")
                while True:
                    try:
                        data, addr = sock.recvfrom(2048)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    if direction == "up":
                        self.client = addr
                    elif addr != self.unit:
                        continue
                    self._forward(direction, data, time.monotonic())
            now = time.monotonic()
            while self._timers and self._timers[0][0] <= now:
                _, _, direction, data = heapq.heappop(self._timers)
                self._out(direction, data)
