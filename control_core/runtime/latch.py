"""The halt latch: a halt asked from any thread (``request``), latched by the loop's next cycle
with its reason (the reason is set before the state, so a reader never sees a gap)."""
from __future__ import annotations

import logging

from .states import StateError, StateMachine

__all__ = ["HaltLatch"]

log = logging.getLogger("control_core.runtime.loop")


class HaltLatch:
    """The latched reason and the pending request over the state machine."""

    __slots__ = ("sm", "reason", "request")

    def __init__(self, sm: StateMachine):
        self.sm = sm
        self.reason: str | None = None
        self.request: str | None = None

    @property
    def state(self) -> str:
        """The console state; "halted" as soon as a halt was asked (latched before the next cycle)."""
        return "halted" if self.request is not None else self.sm.state

    @property
    def current_reason(self) -> str | None:
        return self.request if self.request is not None else self.reason

    def ask(self, reason: str) -> None:
        if self.request is None and self.sm.state != "halted":
            self.request = reason

    def latch(self, reason: str) -> None:
        """Latch the halt with its reason (lock held)."""
        self.reason = reason
        self.sm.halt()

    def honour(self, fault: str | None, alarm: str | None) -> None:
        """At the start of the control part of a cycle (lock held): a halt request or this cycle's
        fault latches before anything is written; motion while halted is added to the reason."""
        if self.request is not None:
            fault = self.request
        if fault is not None and self.sm.state != "halted":
            log.warning("halt: %s", fault)
            self.latch(fault)
        self.request = None
        if alarm is not None and self.sm.state == "halted" and "platform moving while" not in (self.reason or ""):
            # Motion while halted: the halt stays latched (its cause first), the reason says it too.
            log.warning("%s", alarm)
            self.reason = f"{self.reason}; then {alarm}" if self.reason else alarm

    def check_reset(self, driver) -> None:
        """A reset may clear the halt: StateError when not halted, while a halt is being latched, or
        when the driver cannot ``recover()`` (the halt stays latched)."""
        state = self.sm.state
        if state != "halted" and self.request is None:
            raise StateError(f"reset clears a halt; the console is {state}")
        if self.request is not None and state != "halted":
            raise StateError("the halt is being latched; retry")
        recover = getattr(driver, "recover", None)
        if recover is not None:
            try:
                recover()
            except Exception as exc:
                raise StateError(f"cannot reset: {exc}") from None

    def clear(self) -> None:
        self.reason = None
