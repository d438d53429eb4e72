"""The shared-memory layouts between the console's processes, defined once (standard library only).

`HaltChannel`: one loop process's halt requests and heartbeat, written by the console server
(``LoopProcess.halt``) and by the halt port's listener, read by the loop process.
`ListenerBoard`: what the halt port's listener tells the console server (its pid, heartbeat and
scheduling, the halts it posted).
"""
from __future__ import annotations

import os
import time

__all__ = ["HaltChannel", "ListenerBoard", "wake"]


def wake(conn, byte: bytes = b"h") -> None:
    """One byte on a non-blocking wake-up pipe; never blocks, never raises (a full pipe has
    wake-ups pending already; a closed one has no reader left)."""
    try:
        os.write(conn.fileno(), byte)
    except (BlockingIOError, OSError, ValueError):
        pass


class HaltChannel:
    """Shared memory of one loop process: the halt requests and the heartbeat.

    ``halt_seq`` counts halt requests; the reason of request n is in slot n mod `SLOTS`
    (`SLOT_BYTES` bytes of UTF-8, NUL-padded). ``acked`` is the number of the last request the
    loop holds (a poster leaves the reason of the first pending one alone). ``heartbeat`` is the
    ``time.monotonic()`` of the last cycle's start (the clock is system-wide: the parent compares
    it with its own) and ``cycles`` counts the beats.
    """

    SLOTS = 8
    SLOT_BYTES = 256

    def __init__(self, ctx) -> None:
        self.halt_seq = ctx.RawValue("Q", 0)
        self.acked = ctx.RawValue("Q", 0)
        self.reasons = ctx.RawArray("c", self.SLOTS * self.SLOT_BYTES)
        self.heartbeat = ctx.RawValue("d", 0.0)
        self.cycles = ctx.RawValue("Q", 0)

    def write_reason(self, seq: int, reason: str | bytes) -> None:
        data = reason if isinstance(reason, bytes) else reason.encode("utf-8", "replace")
        data = data[: self.SLOT_BYTES - 1]
        start = (seq % self.SLOTS) * self.SLOT_BYTES
        self.reasons[start:start + self.SLOT_BYTES] = data.ljust(self.SLOT_BYTES, b"\0")

    def reason(self, seq: int) -> str:
        start = (seq % self.SLOTS) * self.SLOT_BYTES
        text = bytes(self.reasons[start:start + self.SLOT_BYTES]).split(b"\0", 1)[0]
        return text.decode("utf-8", "ignore") or "operator halt"

    def post(self, reason: str | bytes, acked: int | None = None) -> int:
        """Post one halt request: the reason, then the number (the loop reads the number first).
        The slot of the first request the loop has not taken (after ``acked``, by default the
        loop's own count) keeps its reason: past `SLOTS` pending requests, later ones only
        count. Returns the request's number. The caller wakes the loop (`wake`)."""
        seq = self.halt_seq.value + 1
        if seq - (self.acked.value if acked is None else acked) <= self.SLOTS:
            self.write_reason(seq, reason)
        self.halt_seq.value = seq
        return seq

    def beat(self) -> None:
        """The loop's heartbeat: the start of a cycle."""
        self.heartbeat.value = time.monotonic()
        self.cycles.value += 1


class ListenerBoard:
    """What the halt port's listener tells the server, in shared memory (created by the server,
    kept across listener restarts): its pid, heartbeat and scheduling, and the halts it posted
    (a count and a ring of the last `RING`: the loop process each went to, the time and the
    client)."""

    RING = 32
    CLIENT_BYTES = 64

    def __init__(self, ctx) -> None:
        self.pid = ctx.RawValue("q", 0)
        self.beat = ctx.RawValue("d", 0.0)
        self.rt_priority = ctx.RawValue("i", -1)   # -1: not known yet; 0: normal scheduling
        self.posted = ctx.RawValue("Q", 0)
        self.ring_gen = ctx.RawArray("q", self.RING)
        self.ring_time = ctx.RawArray("d", self.RING)
        self.ring_client = ctx.RawArray("c", self.RING * self.CLIENT_BYTES)

    def record(self, gen: int, client: str) -> None:
        """One halt posted (to loop process ``gen``, 0: none) for ``client``."""
        i = self.posted.value
        k = i % self.RING
        self.ring_gen[k] = gen
        self.ring_time[k] = time.time()
        start = k * self.CLIENT_BYTES
        peer = client.encode("ascii", "replace")[: self.CLIENT_BYTES - 1]
        self.ring_client[start:start + self.CLIENT_BYTES] = peer.ljust(self.CLIENT_BYTES, b"\0")
        self.posted.value = i + 1

    def client(self, i: int) -> str:
        start = (i % self.RING) * self.CLIENT_BYTES
        return bytes(self.ring_client[start:start + self.CLIENT_BYTES]).split(b"\0", 1)[0].decode("ascii", "replace")
