"""The one interface the console server has to its control loop (`LoopHandle`), and its
in-thread variant (`ThreadedLoop`).

Two variants implement it: `ThreadedLoop`, the core's `ControlLoop` cycling in a thread of the
console process, and `server.loop_host.process.LoopProcess`, a proxy of a `ControlLoop` cycling
in a supervised process of its own. The runtime, the routers, the telemetry hub, the journal
and the 3D view use only what `LoopHandle` declares, so either variant can take the other's
place; neither is told apart from the other anywhere. The loop's commands are not written out
here: each one declared in `control_core.runtime.commands` is a member, with its declared arguments.
"""
from __future__ import annotations

import logging
import threading
from typing import Callable, Protocol, runtime_checkable


from control_core.hardware.interface import Driver
from control_core.runtime.loop import ControlLoop
from control_core.model.statics import Payload

from .child import PlantPayload
from .commands import protocol_members
from .realtime import freeze_heap, set_realtime_priority
from ..api.telemetry_frame import telemetry_frame

__all__ = ["LoopHandle", "ThreadedLoop"]

log = logging.getLogger(__name__)


@runtime_checkable
class LoopHandle(Protocol):
    """A control loop as the console server drives it (units: cm, rad, s, V).

    Reads (``state``, ``halt_reason``, ``snapshot()``, ``timing()``...) never wait for a cycle;
    ``halt()`` never raises and never blocks. Commands raise `control_core.runtime.loop.StateError`
    when the console's state does not allow them, ValueError for a bad argument, and (process
    variant) `server.loop_host.process.LoopUnavailable` while the loop is down. The commands
    (start_run, reset, set_thresholds, set_payload, park, engage, move, stream_*, run_metrics)
    are those of `control_core.runtime.commands`, one member each.
    """

    #: Called with (run_id, status, metrics) when a run ends.
    on_run_end: Callable[[str, str, dict], None] | None

    @property
    def state(self) -> str: ...

    @property
    def halt_reason(self) -> str | None: ...

    @property
    def run_id(self) -> str | None: ...

    @property
    def mode(self) -> str:
        """"simulator" or "hardware": the driver the loop runs on."""

    @property
    def payload(self) -> Payload: ...

    @property
    def calibration_id(self) -> str | None:
        """The calibration in force (docs/SPEC.md section 12b), None: nominal."""

    # --- life cycle
    def start(self) -> None:
        """Begin cycling at the configured rate (idempotent)."""

    def close(self) -> None:
        """Stop cycling, valves safe, driver released."""

    # --- commands: one member per command declared in control_core.runtime.commands
    vars().update(protocol_members())

    def halt(self, reason: str = "operator halt") -> None: ...

    def thresholds(self) -> dict: ...

    # --- the shared halt channel (server/halt/port.py posts to it from a process of its own)
    def halt_handles(self) -> dict | None:
        """What another process needs to post halts straight to the loop: ``{"gen": the loop
        process's pid, "channel": its `server.loop_host.shared_state.HaltChannel`, "wake": its
        wake-up pipe}``; None when it cannot (a loop in this process, or a loop process that is
        down)."""

    @property
    def pid(self) -> int:
        """Process id of the process cycling the loop (0: this process)."""

    @property
    def failure(self) -> str | None:
        """Why the loop is down (process variant), None while it works."""

    # --- reads
    def snapshot(self) -> dict: ...

    def timing(self) -> dict: ...


class ThreadedLoop(PlantPayload, ControlLoop):
    """The control loop in a thread of the console process (``serve --loop-thread``).

    `start` runs ``run_realtime`` in a daemon thread under SCHED_FIFO ``rt_priority`` (0: normal
    scheduling) on deadlines ``wall_period`` s apart (default one control period; shorter for a
    simulator run faster than real time); `close` stops the thread and releases the driver.
    `set_payload` also puts the payload on the simulated platform (`PlantPayload`).
    """

    def __init__(self, cfg, driver: Driver, payload: Payload | None = None, record_sink=None, *,
                 wall_period: float | None = None, rt_priority: int = 0) -> None:
        super().__init__(cfg, driver, payload, record_sink=record_sink)
        self.wall_period = self.dt if wall_period is None else float(wall_period)
        self.rt_priority = int(rt_priority)
        self._stop_cycling = threading.Event()
        self._thread: threading.Thread | None = None

    def snapshot(self) -> dict:
        """The latest telemetry frame (built here, at the server's edge, from the loop's status)."""
        return telemetry_frame(self.status())

    def halt_handles(self) -> dict | None:
        """None: a loop in this process has no shared halt channel; the halt port's halts reach
        it through the server (``halt``)."""
        return None

    @property
    def pid(self) -> int:
        return 0

    @property
    def failure(self) -> str | None:
        return None

    def start(self) -> None:
        if self._thread is not None:
            return
        freeze_heap()   # as the loop process does: the server's heap out of the collector's scans
        self._thread = threading.Thread(target=self._cycle_forever, name="control-loop", daemon=True)
        self._thread.start()

    def _cycle_forever(self) -> None:
        set_realtime_priority(self.rt_priority)
        try:
            self.run_realtime(self._stop_cycling, period=self.wall_period)
        except Exception:
            log.exception("the control loop ended with an error")
            raise

    def close(self, timeout: float = 5.0) -> None:
        self._stop_cycling.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.driver.close()

