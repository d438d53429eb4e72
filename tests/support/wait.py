"""Poll for a condition with a deadline, instead of sleeping a fixed time and hoping."""
from __future__ import annotations

import time
from typing import Callable, TypeVar

T = TypeVar("T")


class WaitTimeout(AssertionError):
    """The awaited condition did not hold within the deadline (an assertion failure)."""


def wait_until(predicate: Callable[[], T], timeout: float = 10.0, what: str = "the condition",
               interval: float = 0.01, detail: Callable[[], object] | None = None) -> T:
    """Call `predicate` every `interval` s until it returns something truthy, and return that.
    Fails (WaitTimeout, an AssertionError) after `timeout` s, saying `what` was awaited, and
    `detail()` (e.g. the last state seen) when given."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            extra = ""
            if detail is not None:
                try:
                    extra = f"; last seen: {detail()}"
                except Exception as exc:  # the detail is a help, never the failure itself
                    extra = f"; (no detail: {exc!r})"
            raise WaitTimeout(f"waited {timeout:g} s for {what}{extra}")
        time.sleep(interval)


def hold_for(predicate: Callable[[], object], duration: float, what: str = "the condition",
             interval: float = 0.01) -> None:
    """Assert that `predicate` stays truthy for `duration` s (a claim that something does NOT
    happen needs a span of time; this checks it all along rather than once at the end)."""
    deadline = time.monotonic() + duration
    while True:
        assert predicate(), f"{what} stopped holding within {duration:g} s"
        if time.monotonic() >= deadline:
            return
        time.sleep(interval)
