"""The commands a UDP driver sent in its session, and the faults the unit's SENSOR frames reveal
against them: an acknowledgement of a command never sent, too many commands not applied, valves
disabled although enabled, the unit's watchdog tripped while the valves were driven."""
from __future__ import annotations

from collections import deque

from . import protocol
from .protocol import SensorMsg

__all__ = ["SENT_WINDOW", "CommandLedger", "unit_fault"]

SENT_WINDOW = 256   # commands remembered for the acknowledgement check


class CommandLedger:
    """The last :data:`SENT_WINDOW` command seqs of the session, each with (enable, driving)."""

    def __init__(self):
        self.sent: deque = deque(maxlen=SENT_WINDOW)
        self.by_seq: dict[int, tuple[bool, bool]] = {}

    def clear(self) -> None:
        self.sent.clear()
        self.by_seq.clear()

    def record(self, seq: int, enable: bool, driving: bool) -> None:
        if len(self.sent) == self.sent.maxlen:
            self.by_seq.pop(self.sent[0], None)
        self.sent.append(seq)
        self.by_seq[seq] = (bool(enable), driving)

    def ack_fault(self, ack: int, max_unacked: int, driving: bool, valves_enabled: bool) -> tuple[str, str] | None:
        """(fault kind, message) when the unit's acknowledgement `ack` does not match what was
        sent, lags more than `max_unacked` commands, or the valves are disabled although the
        acknowledged command enabled them while driving; else None."""
        sent = self.sent
        last = sent[-1] if sent else 0
        acked = self.by_seq.get(ack)
        older = bool(sent) and ack < sent[0]
        if ack == 0:
            lag = len(sent)
        elif acked is not None or older:
            lag = sum(1 for s in sent if s > ack)
        else:
            return ("ack_mismatch", f"I/O unit acknowledges command #{ack}, which this console did not send "
                                    f"in this session (last sent #{last})")
        if lag > max_unacked:
            return ("ack_lag", f"I/O unit has not applied the last {lag} commands (acknowledges #{ack}, last "
                               f"sent #{last}; at most {max_unacked} may be pending)")
        if acked is not None and acked[0] and acked[1] and driving and not valves_enabled:
            return ("valves_disabled", f"I/O unit reports its valves disabled although command #{ack} "
                                       "enabled them (unit interlock or fault)")
        return None


def unit_fault(msg: SensorMsg, trips_before: int | None, driving: bool, ledger: CommandLedger,
               lock, max_unacked: int) -> tuple[str, str] | None:
    """The unit's alarms and acknowledgement in `msg` against what was sent: (fault kind,
    message) or None. `lock` guards `ledger` against the sending thread."""
    status = msg.status
    tripped = bool(status & protocol.WATCHDOG_TRIPPED) or (
        trips_before is not None and msg.watchdog_trips != trips_before)
    # In lockstep the plant moves only on commands, so a trip while the controller paused
    # changed nothing physically (the next command both re-enables and advances).
    if tripped and driving and not status & protocol.LOCKSTEP:
        return ("watchdog", f"I/O unit watchdog tripped while the valves were driven (no command reached it "
                            f"in its watchdog time; {msg.watchdog_trips} trips since its boot)")
    with lock:
        return ledger.ack_fault(msg.cmd_ack, max_unacked, driving, bool(status & protocol.VALVES_ENABLED))
