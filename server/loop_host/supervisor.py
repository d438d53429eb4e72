"""Supervision of a helper process, written once (standard library only): start it and wait
until it says it is up, watch its exit and its heartbeat, kill it, and back off between
restarts in a row. Used by the loop process's host (`server.loop_host.process`) and by the
halt port's supervisor (`server.halt.port`); each says what a failure means for it.
"""
from __future__ import annotations

import queue
import time
from dataclasses import dataclass
from multiprocessing.connection import wait as wait_for_ready
from typing import Callable

__all__ = ["StartFailed", "Failure", "ProcessWatch", "Backoff", "start_process", "kill", "queue_ready"]


class StartFailed(RuntimeError):
    """A process that did not come up: it reported why, exited, or did not answer in time (it
    is killed)."""


@dataclass(frozen=True)
class Failure:
    """Why a supervised process is no longer fit: it ``died`` (with ``exitcode``) or ``stalled``
    (no heartbeat for ``gap`` s)."""

    kind: str
    pid: int
    exitcode: int | None = None
    gap: float = 0.0


def kill(proc, timeout: float = 5.0) -> None:
    """SIGKILL a process (when alive) and reap it."""
    if proc.is_alive():
        proc.kill()
    proc.join(timeout)


def start_process(ctx, target: Callable, args: tuple, name: str, ready: Callable[..., str | None],
                  timeout_s: float, poll_s: float = 0.005):
    """Start ``target(*args)`` as a daemon process of ``ctx`` and wait until it is up.

    ready(proc, budget_s) : "ok" when the process is up, an error message when it reported one, None
        when not yet (after waiting up to ``budget_s``).
    Returns the process; StartFailed (the process killed) when it reported an error, exited, or
    was not up within ``timeout_s``.
    """
    proc = ctx.Process(target=target, name=name, args=args, daemon=True)
    proc.start()
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            why = f"did not answer within {timeout_s:g} s"
            break
        got = ready(proc, min(remaining, poll_s))
        if got == "ok":
            return proc
        if got is not None:
            why = got
            break
        if not proc.is_alive():
            last = ready(proc, 0.05)  # a last word sent before it exited
            why = last if last not in (None, "ok") else f"exited at start (exit {proc.exitcode})"
            break
    kill(proc)
    raise StartFailed(why)


def queue_ready(q) -> Callable[..., str | None]:
    """A `start_process` ``ready`` reading the process's word from a queue ("ok" or why not)."""
    def ready(proc, budget: float) -> str | None:
        try:
            return str(q.get(timeout=max(budget, 0.001)))
        except queue.Empty:
            return None
    return ready


class ProcessWatch:
    """One supervised process: its exit (its sentinel) and its heartbeat (a shared ``d`` value
    holding the ``time.monotonic()`` of its last beat; the clock is system-wide).

    A heartbeat older than ``stale_after_s`` is a stall once the watch is armed: at once, or
    (``beats`` given) after ``arm_after_beats`` beats or ``arm_after_s`` s from the watch's start,
    whichever comes first (a process's first beats may come late while it warms up).
    """

    def __init__(self, proc, heartbeat, stale_after_s: float, beats=None, arm_after_beats: int = 0,
                 arm_after_s: float = 0.0) -> None:
        self.proc = proc
        self.heartbeat = heartbeat
        self.stale_after_s = float(stale_after_s)
        self._beats = beats
        self._arm_after_beats = arm_after_beats
        self._arm_deadline = time.monotonic() + arm_after_s
        self._armed = beats is None

    def wait(self, timeout: float, also: tuple = ()) -> list:
        """Until the process exits, one of ``also`` is ready, or ``timeout`` s; what is ready."""
        try:
            return wait_for_ready([self.proc.sentinel, *also], timeout=timeout)
        except OSError:
            return []

    def armed(self) -> bool:
        if not self._armed:
            self._armed = (self._beats.value >= self._arm_after_beats or time.monotonic() > self._arm_deadline)
        return self._armed

    def check(self) -> Failure | None:
        """Died (reaped), stalled, or None while it is fit."""
        proc = self.proc
        if not proc.is_alive():
            proc.join(1.0)
            return Failure("died", proc.pid, exitcode=proc.exitcode)
        gap = time.monotonic() - self.heartbeat.value
        if self.armed() and gap > self.stale_after_s:
            return Failure("stalled", proc.pid, gap=gap)
        return None

    def kill(self, timeout: float = 5.0) -> None:
        kill(self.proc, timeout)


class Backoff:
    """Restarts in a row: past ``free`` failures within ``window_s``, each new attempt waits
    ``base_s``·2^(failures − free) s, at most ``cap_s`` (a process that cannot start must not
    take the machine's CPU)."""

    def __init__(self, free: int = 3, window_s: float = 10.0, base_s: float = 0.05, cap_s: float = 1.0) -> None:
        self.free, self.window_s, self.base_s, self.cap_s = free, window_s, base_s, cap_s
        self._failures: list[float] = []

    def failed(self) -> float:
        """Count one failure now; the wait before the next attempt, s (0: none)."""
        now = time.monotonic()
        self._failures = [t for t in self._failures if now - t < self.window_s] + [now]
        n = len(self._failures)
        return min(self.cap_s, self.base_s * 2 ** (n - self.free)) if n > self.free else 0.0
