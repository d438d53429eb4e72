"""The UDP driver's bookkeeping of the link: its counters, the refused datagrams by reason, the
faults by kind, and the transport delay baseline of the SENSOR frames."""
from __future__ import annotations

import math

from .protocol import LinkEvents, ProtocolError, SensorMsg, Status

__all__ = ["DRIVER_COUNTERS", "DelayBaseline", "LinkCounters"]

#: The driver's counters (:meth:`UdpHardwareDriver.stats`), each with its meaning.
DRIVER_COUNTERS = {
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

_EVENT_OF_REASON = {"mac": "bad_mac", "foreign": "foreign", "replay": "replayed", "no_session": "no_session"}


class DelayBaseline:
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


class LinkCounters:
    """The counters of :data:`DRIVER_COUNTERS` (``counts``), refused datagrams by reason, faults
    by kind and the largest transport delay; refusals are also logged (throttled) by ``events``."""

    def __init__(self, events: LinkEvents):
        self.counts = dict.fromkeys(DRIVER_COUNTERS, 0)
        self.rejected_by_reason = {r: 0 for r in ProtocolError.REASONS + ("foreign", "replay", "no_session")}
        self.faults_by_kind: dict[str, int] = {}
        self.max_delay = 0.0
        self.events = events

    def reject(self, reason: str, message: str) -> None:
        """One datagram refused for `reason` (a ProtocolError reason, foreign, replay, no_session)."""
        self.counts["rejected"] += 1
        self.rejected_by_reason[reason] += 1
        self.events.note(_EVENT_OF_REASON.get(reason, "malformed"), message)

    def note_fault(self, kind: str) -> None:
        self.faults_by_kind[kind] = self.faults_by_kind.get(kind, 0) + 1

    def stats(self, last_msg: SensorMsg | None, *, send_errors: int, kernel_ts: bool,
              last_seq: int | None, boot_id: int | None) -> dict:
        """The driver's counters, the refusals by reason, the largest delay (s) and the unit's own
        view from the last frame returned."""
        out = dict(self.counts)
        out["send_errors"] = send_errors
        out["rejected_by_reason"] = {k: v for k, v in self.rejected_by_reason.items() if v}
        out["max_delay_s"] = self.max_delay
        out["kernel_timestamps"] = kernel_ts
        m = last_msg
        out["io_status"] = [f.name for f in Status if m is not None and m.status & f]
        out["io_rejected"] = m.rx_rejected if m is not None else 0
        out["io_watchdog_trips"] = m.watchdog_trips if m is not None else 0
        out["last_seq"] = last_seq
        out["boot_id"] = boot_id
        return out

    def link_stats(self, last_msg: SensorMsg | None) -> dict:
        """The link's security and health counters (see :meth:`UdpHardwareDriver.link_stats`)."""
        st = self.counts
        r = self.rejected_by_reason
        m = last_msg
        return {
            "bad_mac": r["mac"], "foreign": r["foreign"], "replayed": r["replay"],
            "no_session": r["no_session"],
            "malformed": sum(v for k, v in r.items() if k not in ("mac", "foreign", "replay", "no_session")),
            "lost": st["lost"], "late": st["late"], "duplicates": st["duplicates"],
            "out_of_order": st["out_of_order"], "timeouts": st["timeouts"],
            "sessions": st["sessions"], "unit_restarts": st["resyncs"],
            "faults": dict(self.faults_by_kind),
            "io_rejected": m.rx_rejected if m is not None else 0,
            "io_watchdog_trips": m.watchdog_trips if m is not None else 0,
        }
