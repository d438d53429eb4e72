"""The loop process's side: the `ControlLoop` on its supervised driver, cycling in the
process's main thread, and the three helper threads that serve it (telemetry publisher,
command server, halt watcher). Started by `server.loop_host.process.LoopProcess`.

Commands come as (request id, name, keyword arguments) and run through
`server.loop_host.commands.dispatch` (the declaration of `control_core.runtime.commands`: nothing else
is callable); the one command of the host itself is ``stop``.
"""
from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from collections import deque
from typing import Callable

from .realtime import LOOP_SWITCH_INTERVAL_S, freeze_heap, set_realtime_priority
from .commands import dispatch
from .shared_state import HaltChannel

log = logging.getLogger(__name__)

#: What the host itself answers, besides the loop's commands.
HOST_COMMANDS = ("stop",)
#: The loop process sends the parent at most one telemetry message per this many seconds (the
#: websocket's highest frame rate, ``serve --telemetry-hz`` 100): at a faster control rate one
#: message carries the records of several cycles. A message per cycle at 1 kHz would keep the
#: publisher, a thread under SCHED_FIFO, busy for a sixth of a core, within the kernel's
#: real-time budget that the loop's own thread needs.
PUBLISH_MIN_PERIOD_S = 0.01


class PlantPayload:
    """A `ControlLoop` (mixed in before it) whose payload in force is also what sits on the
    simulated platform: ``set_payload`` puts it on the driver once the loop took it."""

    def set_payload(self, payload) -> None:
        super().set_payload(payload)
        self.driver.set_payload(payload)


class _HaltInbox:
    """Child side: turns the posted halt requests into ``ControlLoop.halt`` calls (first one wins)."""

    def __init__(self, channel: HaltChannel) -> None:
        self.channel = channel
        self.seen = 0
        self.loop = None
        self._lock = threading.Lock()

    def take(self) -> None:
        if self.channel.halt_seq.value == self.seen:
            return
        with self._lock:
            seq = self.channel.halt_seq.value
            if seq == self.seen:
                return
            self.loop.halt(self.channel.reason(self.seen + 1))
            self.seen = seq  # only once the loop holds the request: the parent's "acknowledged"
            self.channel.acked.value = seq


class _SupervisedDriver:
    """The loop's driver as the loop sees it in its process: at the top of every cycle (its
    read) it beats the heartbeat and honours a posted halt before the sensors are read."""

    def __init__(self, driver, channel: HaltChannel, inbox: _HaltInbox) -> None:
        self._driver = driver
        self._channel = channel
        self._inbox = inbox

    def read(self):
        channel = self._channel
        channel.beat()
        if channel.halt_seq.value != self._inbox.seen:
            self._inbox.take()
        return self._driver.read()

    def __getattr__(self, name: str):
        return getattr(self._driver, name)


def spec_url(driver_spec: dict) -> str:
    """The driver registry's URL of a driver spec: its "url", else one made of the simulator's
    "plant" and "seed"."""
    if driver_spec.get("url"):
        return driver_spec["url"]
    kind = driver_spec.get("kind")
    if kind != "simulator":
        raise ValueError(f"driver spec {driver_spec!r}: a url is needed unless kind is 'simulator'")
    from control_core.hardware.registry import simulator_url
    return simulator_url(driver_spec.get("plant", "realistic"), driver_spec.get("seed"))


def build_spec_driver(cfg, driver_spec: dict, payload):
    from control_core.hardware.registry import build_driver
    return build_driver(spec_url(driver_spec), cfg, payload=payload, initial_pose=driver_spec.get("initial_pose"))


def publish_time(beat: float, last: float, period: float, wall_period: float) -> float:
    """When the loop process sends its next telemetry message (monotonic s): half a wall cycle
    after a cycle started (`beat`, the heartbeat), when the loop thread is idle, so building and
    pickling the message never holds the GIL at a deadline; about one message per control
    `period` after the `last` one (s), however fast the cycles run (`wall_period`, s)."""
    wake = beat + 0.5 * wall_period
    earliest = last + period - 0.5 * wall_period
    if wake < earliest:
        wake += math.ceil((earliest - wake) / wall_period) * wall_period
    return wake


def publish_period(dt: float) -> float:
    """The period of the loop process's telemetry messages, s, at the control period `dt` (s)."""
    return max(float(dt), PUBLISH_MIN_PERIOD_S)


def child_main(cfg, driver_spec, payload, cmd_conn, tel_conn, wake_conn, channel: HaltChannel, speed: float,
               ready, rt_priority: int = 0, loop_class=None) -> None:
    """Entry point of the loop process: build the loop on its driver (or report why not), start
    its helper threads, then cycle in this thread until stopped or disconnected."""
    sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)  # the loop thread gets the GIL back quickly from the helpers
    try:
        child = LoopChild(cfg, driver_spec, payload, cmd_conn, tel_conn, wake_conn, channel, rt_priority, speed,
                          loop_class)
    except Exception as exc:  # report the failure to the parent instead of dying silently
        ready.put(f"{type(exc).__name__}: {exc}")
        return
    freeze_heap()   # a full collection of the start-up heap would stall the loop's first cycles
    channel.heartbeat.value = time.monotonic()
    ready.put("ok")
    child.start_helpers()
    child.cycle()


class LoopChild:
    """The loop process's side: the `ControlLoop` on its supervised driver, and the three helper
    threads that serve it (telemetry publisher, command server, halt watcher)."""

    def __init__(self, cfg, driver_spec, payload, cmd_conn, tel_conn, wake_conn, channel: HaltChannel,
                 rt_priority: int, speed: float = 1.0, loop_class=None) -> None:
        from control_core.runtime.loop import ControlLoop

        from ..api.telemetry_frame import telemetry_frame
        loop_class = hosted_class(loop_class or ControlLoop)
        self.telemetry_frame = telemetry_frame
        self.cmd_conn, self.tel_conn, self.wake_conn = cmd_conn, tel_conn, wake_conn
        self.rt_priority = rt_priority
        self.inbox = _HaltInbox(channel)
        self.driver = build_spec_driver(cfg, driver_spec, payload)
        self.pending: deque = deque()   # cycle records not yet published
        self.loop = loop_class(cfg, _SupervisedDriver(self.driver, channel, self.inbox), payload,
                                record_sink=self.pending.append)
        self.inbox.loop = self.loop
        # Simulated time faster than real time: the same cycles on a shorter wall period.
        dt = self.loop.dt
        self.wall_period = dt / speed if self.driver.mode == "simulator" and speed > 0 else dt
        self.stop = threading.Event()
        self._status_lock = threading.Lock()
        self._stamp = 0

    def status(self) -> dict:
        """The loop's status, stamped. The acknowledged halt number is read before the state: a
        status that acknowledges a halt always shows it (the loop holds the request by then)."""
        loop = self.loop
        with self._status_lock:
            self._stamp += 1
            seen = self.inbox.seen
            return {"stamp": self._stamp, "halt_seq": seen, "state": loop.state, "halt_reason": loop.halt_reason,
                    "run_id": loop.run_id, "thresholds": loop.thresholds(), "timing": loop.timing()}

    def disconnected(self) -> None:
        self.stop.set()
        self.loop.halt("console server disconnected")

    def publisher(self) -> None:
        """Every control period, at most every `PUBLISH_MIN_PERIOD_S`: the new cycle records (a run's
        terminal record carries its end), the telemetry frame and the status."""
        period = publish_period(self.loop.dt)
        beat = self.inbox.channel.heartbeat
        last = time.monotonic()
        while not self.stop.is_set():
            wake = publish_time(beat.value, last, period, self.wall_period)
            time.sleep(max(0.0, min(wake - time.monotonic(), period)))
            last = time.monotonic()
            batch = _drain(self.pending)
            try:
                self.tel_conn.send((batch, self.telemetry_frame(self.loop.status()), self.status()))
            except (BrokenPipeError, EOFError, OSError):
                self.disconnected()
                return

    def halt_watcher(self) -> None:
        """Woken by the parent's byte on the wake pipe: take the posted halt at once."""
        fd = self.wake_conn.fileno()
        while not self.stop.is_set():
            try:
                data = os.read(fd, 256)
            except InterruptedError:
                continue
            except OSError:
                data = b""
            self.inbox.take()
            if not data:  # the server's end is closed: it is gone
                self.disconnected()
                return

    def commands(self) -> None:
        """Serve the parent's commands, one at a time, each answered with the status after it."""
        while not self.stop.is_set():
            try:
                if not self.cmd_conn.poll(0.2):
                    continue
                req_id, name, kwargs = self.cmd_conn.recv()
            except (EOFError, OSError):
                self.disconnected()
                return
            self.inbox.take()  # a halt posted before this command is in force before it runs
            answer = self._answer(req_id, name, kwargs)
            try:
                self.cmd_conn.send(answer)
            except (BrokenPipeError, EOFError, OSError):
                self.disconnected()
                return
            if name == "stop":
                return

    def _answer(self, req_id: int, name: str, kwargs: dict) -> tuple:
        from control_core.control.laws import ParameterLimitError
        from control_core.runtime.loop import StateError

        try:
            return (req_id, "ok", self._run_command(name, kwargs), self.status())
        except ParameterLimitError as exc:   # its items (field, value, limit, unit) cross too
            return (req_id, "error", (type(exc).__name__, str(exc), exc.items), self.status())
        except (StateError, ValueError) as exc:
            return (req_id, "error", (type(exc).__name__, str(exc)), self.status())
        except Exception as exc:
            log.exception("loop command %s failed", name)
            return (req_id, "error", (type(exc).__name__, str(exc)), self.status())

    def _run_command(self, name: str, kwargs: dict):
        if name == "stop":
            self.stop.set()
            return None
        if not isinstance(kwargs, dict):
            raise ValueError(f"loop command {name!r}: keyword arguments expected, got {type(kwargs).__name__}")
        return dispatch(self.loop, name, kwargs)

    def _helper(self, target: Callable[[], None]) -> Callable[[], None]:
        """`target` for a helper thread. The helpers share the loop's GIL: at normal priority, one
        preempted by another process while it holds the GIL stalls the real-time loop behind it (a
        priority inversion). Under SCHED_FIFO one level below the loop they finish their short
        work and let go."""
        def run() -> None:
            if self.rt_priority > 1:
                try:
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority - 1))
                except (AttributeError, OSError):
                    pass  # the loop itself says whether real-time scheduling is allowed
            target()
        return run

    def start_helpers(self) -> None:
        for name, target in (("loop-publisher", self.publisher), ("loop-commands", self.commands),
                             ("loop-halt-watcher", self.halt_watcher)):
            threading.Thread(target=self._helper(target), name=name, daemon=True).start()

    def cycle(self) -> None:
        """Run the loop in this thread until stopped (deadlines `wall_period` apart); the driver is
        closed (valves safe) at the end."""
        loop = self.loop
        if self.rt_priority > 0:
            set_realtime_priority(self.rt_priority)  # this (the loop's) thread; its helpers one level below
        try:
            loop.run_realtime(self.stop, period=self.wall_period)
        finally:
            self.stop.set()
            self.driver.close()


def _drain(queue: deque) -> list:
    out = []
    while queue:
        out.append(queue.popleft())
    return out

def hosted_class(loop_class: type) -> type:
    """``loop_class`` (a `ControlLoop` class) as the loop process runs it: with `PlantPayload`."""
    if issubclass(loop_class, PlantPayload):
        return loop_class
    return type(f"Hosted{loop_class.__name__}", (PlantPayload, loop_class), {"__module__": __name__})
