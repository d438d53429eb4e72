"""The emulated I/O unit's counters: what it received, answered, refused (by reason) and sent.
Written by the unit's thread, read from any thread (one lock)."""
from __future__ import annotations

import threading

from .protocol import ProtocolError

__all__ = ["UNIT_COUNTERS", "UnitCounters"]

#: The unit's counters (:meth:`Emulator.stats`), each with its meaning.
UNIT_COUNTERS = {
    "commands_received": "valid new COMMAND frames applied",
    "commands_rejected": "datagrams refused (any reason), see rejected_by_reason",
    "commands_stale": "authentic COMMANDs not newer than the last accepted: ignored",
    "duplicates": "... of which copies of the last accepted one (safe() repeats)",
    "polls": "POLL frames answered",
    "hellos": "authentic HELLOs answered with a WELCOME",
    "sessions": "sessions started (a controller proved its handshake)",
    "watchdog_trips": "watchdog trips",
    "sensor_sent": "SENSOR frames sent",
    "sensor_dropped": "by fault injection (drop_sensor_frames)",
    "send_errors": "datagrams the socket did not take",
    "overruns": "free-running: periods the schedule fell behind",
    "steps": "plant periods advanced",
    "commands_refused_fault": "valid COMMANDs not applied: the platform failed",
    "restarts": "simulated unit restarts (restart())",
}

_OWN_KINDS = ("mac", "forged_hello", "foreign", "replay", "no_session", "range")


class UnitCounters:
    """:data:`UNIT_COUNTERS` (``counts``) and the refused datagrams by reason, under ``lock``."""

    def __init__(self):
        self.lock = threading.Lock()   # also guards the emulator's fault injection
        self.counts = dict.fromkeys(UNIT_COUNTERS, 0)
        self.rejected_by_reason = {r: 0 for r in ProtocolError.REASONS + (
            "range", "foreign", "replay", "forged_hello", "no_session")}

    def count(self, key: str, n: int = 1) -> None:
        with self.lock:
            self.counts[key] += n

    def reject(self, reason: str) -> None:
        """One datagram refused for `reason`."""
        with self.lock:
            self.counts["commands_rejected"] += 1
            self.rejected_by_reason[reason] += 1

    def snapshot(self) -> dict:
        """The counters and the non-zero refusals by reason (``rejected_by_reason``)."""
        with self.lock:
            out = dict(self.counts)
            out["rejected_by_reason"] = {k: v for k, v in self.rejected_by_reason.items() if v}
        return out

    def link_stats(self) -> dict:
        """The security counters (see :meth:`Emulator.link_stats`)."""
        with self.lock:
            r = dict(self.rejected_by_reason)
            c = dict(self.counts)
        return {"bad_mac": r["mac"] + r["forged_hello"], "forged_hello": r["forged_hello"],
                "foreign": r["foreign"], "replayed": r["replay"], "no_session": r["no_session"],
                "range": r["range"],
                "malformed": sum(v for k, v in r.items() if k not in _OWN_KINDS),
                "duplicates": c["duplicates"], "sessions": c["sessions"],
                "watchdog_trips": c["watchdog_trips"]}
