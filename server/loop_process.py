"""The control loop in its own process, behind the loop-handle interface, supervised.

Why: in one process, the web server's threads cost a 100 Hz loop 2-3 ms of GIL jitter; in its
own process the loop keeps its deadlines whatever the server does. The parent (the console
server) and the child (the loop) share:

- a halt channel in shared memory (`_Channel`): a halt sequence number and the reason of each
  request, plus a wake-up pipe. ``halt()`` writes the reason, bumps the number and writes one
  byte without blocking, then returns: no lock to wait for, no answer to wait for. In the child
  a watcher thread woken by that byte calls ``ControlLoop.halt`` at once (driver.safe()), and the
  loop's driver, wrapped (`_SupervisedDriver`), looks at the number at the top of every cycle,
  so the halt is latched within the cycle even if the watcher has not run yet;
- a heartbeat in the same shared memory: the time of the last cycle's start, written by the
  loop thread itself;
- commands (parent → child, request/response): start_run, reset, set_thresholds, set_payload,
  run_metrics, query;
- telemetry (child → parent, one batch every control period): the cycle records of the run (for
  the log), the latest telemetry frame (a run's end rides on its terminal record) and the loop's status (state, halt reason, run,
  thresholds, timing). Every read of the state in the parent comes from there: no read ever
  waits for the child.

Supervision: a thread of the parent watches the child. A child that exits ("control loop process
died (exit -9)") or whose heartbeat stops for `STALL_TIMEOUT_S` ("control loop stalled for
1.0 s") is a halt with that reason: the halt is posted (a stopped process that resumes halts
first thing), the child is killed (it never drives a valve again), the run it had is closed as
halted with the reason (its log ends with a halt row, valves zero), the telemetry shows halted
with zero valves, and every command answers `LoopUnavailable` (503 at the edge) until
``reset()`` starts a new loop process with the same driver, payload and thresholds. On the
hardware the I/O unit's watchdog zeroes the valves within its timeout of the last command.
"""
from __future__ import annotations

import dataclasses
import gc
import logging
import math
import multiprocessing as mp
import os
import sys
import threading
import time
from collections import deque
from multiprocessing.connection import wait as wait_for_ready
from typing import Callable

import numpy as np

from .realtime import LOOP_SWITCH_INTERVAL_S, set_realtime_priority

log = logging.getLogger(__name__)

#: A loop whose heartbeat is older than this (s of wall time) is stalled: a halt.
STALL_TIMEOUT_S = 1.0
#: The stall watch starts once the loop has run this many cycles (its first cycles import and
#: warm up; a busy machine may delay them), or this long after the process reported ready (s).
ARM_AFTER_CYCLES = 10
ARM_AFTER_S = 10.0
#: How often the supervisor looks at the heartbeat, s.
SUPERVISE_PERIOD_S = 0.02
#: A command not answered within this is refused with LoopUnavailable (the loop is not declared dead).
COMMAND_TIMEOUT_S = 5.0


class LoopUnavailable(RuntimeError):
    """The control loop process is dead, stalled, being restarted or not answering (HTTP 503)."""


# ---------------------------------------------------------------- shared between the two processes
class _Channel:
    """Shared memory of one loop process: the halt requests and the heartbeat.

    ``halt_seq`` counts halt requests; the reason of request n is in slot n mod `SLOTS`
    (`SLOT_BYTES` bytes of UTF-8, NUL-padded). ``acked`` is the number of the last request the
    loop holds (a poster leaves the reason of the first pending one alone). ``heartbeat`` is the
    ``time.monotonic()`` of the last cycle's start (the clock is system-wide: the parent compares
    it with its own). The halt port's listener (server/halt_port.py) posts to the same fields.
    """

    SLOTS = 8
    SLOT_BYTES = 256

    def __init__(self, ctx) -> None:
        self.halt_seq = ctx.RawValue("Q", 0)
        self.acked = ctx.RawValue("Q", 0)
        self.reasons = ctx.RawArray("c", self.SLOTS * self.SLOT_BYTES)
        self.heartbeat = ctx.RawValue("d", 0.0)
        self.cycles = ctx.RawValue("Q", 0)

    def write_reason(self, seq: int, reason: str) -> None:
        data = reason.encode("utf-8", "replace")[: self.SLOT_BYTES - 1]
        start = (seq % self.SLOTS) * self.SLOT_BYTES
        self.reasons[start:start + self.SLOT_BYTES] = data.ljust(self.SLOT_BYTES, b"\0")

    def reason(self, seq: int) -> str:
        start = (seq % self.SLOTS) * self.SLOT_BYTES
        text = bytes(self.reasons[start:start + self.SLOT_BYTES]).split(b"\0", 1)[0]
        return text.decode("utf-8", "ignore") or "operator halt"


class _HaltInbox:
    """Child side: turns the posted halt requests into ``ControlLoop.halt`` calls (first one wins)."""

    def __init__(self, channel: _Channel) -> None:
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

    def __init__(self, driver, channel: _Channel, inbox: _HaltInbox) -> None:
        self._driver = driver
        self._channel = channel
        self._inbox = inbox

    def read(self):
        channel = self._channel
        channel.heartbeat.value = time.monotonic()
        channel.cycles.value += 1
        if channel.halt_seq.value != self._inbox.seen:
            self._inbox.take()
        return self._driver.read()

    def __getattr__(self, name: str):
        return getattr(self._driver, name)


def _spec_url(driver_spec: dict) -> str:
    """The driver registry's URL of a driver spec: its "url", else one made of the simulator's
    "plant" and "seed"."""
    if driver_spec.get("url"):
        return driver_spec["url"]
    kind = driver_spec.get("kind")
    if kind != "simulator":
        raise ValueError(f"driver spec {driver_spec!r}: a url is needed unless kind is 'simulator'")
    from control_core.drivers.registry import simulator_url
    return simulator_url(driver_spec.get("plant", "realistic"), driver_spec.get("seed"))


def _build_driver(cfg, driver_spec: dict, payload):
    from control_core.drivers.registry import build_driver
    return build_driver(_spec_url(driver_spec), cfg, payload=payload, initial_pose=driver_spec.get("initial_pose"))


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


#: The loop's own commands the child runs as they come (an allow-list: nothing else is callable).
LOOP_COMMANDS = ("start_run", "reset", "set_thresholds", "park", "engage", "move", "stream_start", "stream_stop",
                 "stream_accept", "stream_target", "stream_dropped")


def _child_main(cfg, driver_spec, payload, cmd_conn, tel_conn, wake_conn, channel: _Channel, speed: float,
                ready, rt_priority: int = 0) -> None:
    """Entry point of the loop process: build the loop on its driver (or report why not), start
    its helper threads, then cycle in this thread until stopped or disconnected."""
    sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)  # the loop thread gets the GIL back quickly from the helpers
    try:
        child = _LoopChild(cfg, driver_spec, payload, cmd_conn, tel_conn, wake_conn, channel, rt_priority, speed)
    except Exception as exc:  # report the failure to the parent instead of dying silently
        ready.put(f"{type(exc).__name__}: {exc}")
        return
    # A full collection of the heap built so far (imports, config, the plant) holds the GIL for
    # longer than a control period: freeze it out of the collector's scans, so that a collection
    # during the run only walks what was allocated since.
    gc.collect()
    gc.freeze()
    channel.heartbeat.value = time.monotonic()
    ready.put("ok")
    child.start_helpers()
    child.cycle()


class _LoopChild:
    """The loop process's side: the `ControlLoop` on its supervised driver, and the three helper
    threads that serve it (telemetry publisher, command server, halt watcher)."""

    def __init__(self, cfg, driver_spec, payload, cmd_conn, tel_conn, wake_conn, channel: _Channel,
                 rt_priority: int, speed: float = 1.0) -> None:
        from control_core.loop import ControlLoop

        from .telemetry_frame import telemetry_frame
        self.telemetry_frame = telemetry_frame
        self.cmd_conn, self.tel_conn, self.wake_conn = cmd_conn, tel_conn, wake_conn
        self.rt_priority = rt_priority
        self.inbox = _HaltInbox(channel)
        self.driver = _build_driver(cfg, driver_spec, payload)
        self.pending: deque = deque()   # cycle records not yet published
        self.loop = ControlLoop(cfg, _SupervisedDriver(self.driver, channel, self.inbox), payload,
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
        """Every control period: the new cycle records (a run's terminal record carries its end), the
        telemetry frame and the status."""
        period = self.loop.dt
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
                req_id, name, args = self.cmd_conn.recv()
            except (EOFError, OSError):
                self.disconnected()
                return
            self.inbox.take()  # a halt posted before this command is in force before it runs
            answer = self._answer(req_id, name, args)
            try:
                self.cmd_conn.send(answer)
            except (BrokenPipeError, EOFError, OSError):
                self.disconnected()
                return
            if name == "stop":
                return

    def _answer(self, req_id: int, name: str, args: tuple) -> tuple:
        from control_core.loop import StateError

        from control_core.controllers import ParameterLimitError

        try:
            return (req_id, "ok", self._run_command(name, args), self.status())
        except ParameterLimitError as exc:   # its items (field, value, limit, unit) cross too
            return (req_id, "error", (type(exc).__name__, str(exc), exc.items), self.status())
        except (StateError, ValueError) as exc:
            return (req_id, "error", (type(exc).__name__, str(exc)), self.status())
        except Exception as exc:
            log.exception("loop command %s failed", name)
            return (req_id, "error", (type(exc).__name__, str(exc)), self.status())

    def _run_command(self, name: str, args: tuple):
        loop = self.loop
        if name == "stop":
            self.stop.set()
            return None
        if name == "query":
            return {"mode": loop.mode, "payload": loop.payload}
        if name == "run_metrics":
            return loop.run_metrics(*args)
        if name == "set_payload":
            # On the simulator the payload in force is also what sits on the simulated platform.
            loop.set_payload(*args)
            self.driver.set_payload(*args)
            return None
        if name in LOOP_COMMANDS:
            return getattr(loop, name)(*args)
        raise ValueError(f"unknown loop command {name!r}")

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


# ---------------------------------------------------------------- parent side
class _Child:
    """One loop process and the parent's ends of its channels."""

    def __init__(self, proc, cmd, tel, wake, channel: _Channel, status: dict) -> None:
        self.proc = proc
        self.pid = proc.pid
        self.cmd = cmd
        self.tel = tel
        self.wake = wake
        self.channel = channel
        self.lock = threading.Lock()          # one command at a time on the command pipe
        self.req = 0
        self.status = status
        self.snapshot: dict | None = None
        self.last_record = None
        self.failure: str | None = None       # why this process is no longer the loop
        self.closing = False                  # a requested stop: not a failure
        self.finalized = False
        self.receiver_done = threading.Event()
        self.halt_sent = 0
        self.halt_reasons: dict[int, str] = {}
        self._post_lock = threading.Lock()

    def apply_status(self, status: dict) -> None:
        if status["stamp"] > self.status["stamp"]:
            self.status = status
            for seq in [k for k in self.halt_reasons if k <= status["halt_seq"]]:
                self.halt_reasons.pop(seq, None)

    def post_halt(self, reason: str) -> None:
        """Write the halt request to shared memory and wake the child's watcher; never blocks."""
        if self._post_lock.acquire(blocking=False):  # else another thread is posting one right now
            try:
                seq = self.channel.halt_seq.value + 1
                # The slot of the first halt the child has not taken keeps its reason: past
                # SLOTS pending halts, later ones only count.
                if seq - self.status["halt_seq"] <= _Channel.SLOTS:
                    self.channel.write_reason(seq, reason)
                self.halt_reasons[seq] = reason
                self.channel.halt_seq.value = seq
                self.halt_sent = seq
            finally:
                self._post_lock.release()
        try:
            os.write(self.wake.fileno(), b"h")
        except (BlockingIOError, OSError):  # full (the child has wake-ups to read) or closed
            pass

    def halt_pending(self) -> str | None:
        """The reason of the first halt the child has not acknowledged yet, else None (halts
        posted by another process, the halt port's listener, count too: read in shared memory)."""
        acked = self.status["halt_seq"]
        if max(self.halt_sent, self.channel.halt_seq.value) > acked:
            return self.halt_reasons.get(acked + 1) or self.channel.reason(acked + 1)
        return None

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5.0)

    def close_pipes(self) -> None:
        for conn in (self.cmd, self.wake):
            try:
                conn.close()
            except OSError:
                pass


class LoopProcess:
    """The process variant of `server.loop_handle.LoopHandle`: a proxy of the `ControlLoop` that
    runs in a supervised child process (spawned, and cycling, from construction).

    driver_spec : {"url": a driver registry URL (sim:ideal, udp://host:port, modbus-tcp://...),
    "initial_pose": array | None}; or, for the simulator, {"kind": "simulator", "plant": "ideal" |
    "realistic", "seed": int | None}.
    speed : simulated seconds per wall second (simulator only; 1 = real time).
    stall_timeout_s : a heartbeat older than this (s) is a stalled loop: a halt.
    """

    def __init__(self, cfg, driver_spec: dict, payload=None, record_sink: Callable | None = None,
                 speed: float = 1.0, rt_priority: int = 0, stall_timeout_s: float = STALL_TIMEOUT_S):
        from control_core.statics import Payload

        self.cfg = cfg
        self.dt = 1.0 / cfg.control.rate_hz
        self.record_sink = record_sink
        self.on_run_end: Callable[[str, str, dict], None] | None = None
        self.stall_timeout_s = float(stall_timeout_s)
        self._driver_spec = dict(driver_spec)
        self._speed = speed
        self._rt_priority = rt_priority
        self._payload = payload or Payload()
        from control_core.drivers.registry import driver_mode
        self._mode = driver_mode(_spec_url(driver_spec))
        self._metrics_cache: dict[str, dict] = {}
        self._open_runs: set[str] = set()
        self._runs_lock = threading.Lock()
        self._last_run_id: str | None = None
        self._restart_lock = threading.Lock()
        self._halt_while_down: str | None = None
        self._closing = False
        self._child = self._spawn()

    # ------------------------------------------------------------ life cycle of the child
    def _spawn(self) -> _Child:
        ctx = mp.get_context("spawn")
        cmd, child_cmd = ctx.Pipe()
        tel, tel_child = ctx.Pipe(duplex=False)
        wake_child, wake = ctx.Pipe(duplex=False)
        channel = _Channel(ctx)
        ready = ctx.Queue()
        proc = ctx.Process(target=_child_main, name="stewart-loop",
                           args=(self.cfg, self._driver_spec, self._payload, child_cmd, tel_child, wake_child,
                                 channel, self._speed, ready, self._rt_priority),
                           daemon=True)
        proc.start()
        # The child holds its own copies: without ours, a dead child reads as EOF at once.
        for conn in (child_cmd, tel_child, wake_child):
            conn.close()
        os.set_blocking(wake.fileno(), False)
        try:
            status = ready.get(timeout=60)
        except Exception:
            status = "no answer within 60 s"
        finally:
            ready.close()
        if status != "ok":
            if proc.is_alive():
                proc.kill()
            proc.join(5)
            for conn in (cmd, tel, wake):
                conn.close()
            raise RuntimeError(f"the control loop process failed to start: {status}")
        channel.heartbeat.value = max(channel.heartbeat.value, time.monotonic())
        initial = {"stamp": 0, "halt_seq": 0, "state": "idle", "halt_reason": None, "run_id": None,
                   "thresholds": {"cond_halt": self.cfg.safety.cond_halt,
                                  "cond_rate_warn": self.cfg.safety.cond_rate_warn},
                   "timing": None}
        child = _Child(proc, cmd, tel, wake, channel, initial)
        threading.Thread(target=self._receive, args=(child,), name="loop-telemetry", daemon=True).start()
        threading.Thread(target=self._supervise, args=(child,), name="loop-supervisor", daemon=True).start()
        log.info("control loop process %d started", proc.pid)
        return child

    def _supervise(self, child: _Child) -> None:
        """Watch one child until it is stopped or fails: exit → died, no heartbeat → stalled."""
        arm_deadline = time.monotonic() + ARM_AFTER_S
        armed = False
        while True:
            if wait_for_ready([child.proc.sentinel], timeout=SUPERVISE_PERIOD_S):
                if child.closing:
                    return
                child.proc.join(1.0)
                reason = f"control loop process died (exit {child.proc.exitcode})"
                break
            if child.closing or child.failure is not None:
                return
            now = time.monotonic()
            armed = armed or child.channel.cycles.value >= ARM_AFTER_CYCLES or now > arm_deadline
            gap = now - child.channel.heartbeat.value
            if armed and gap > self.stall_timeout_s:
                reason = f"control loop stalled for {gap:.1f} s"
                break
        self._fail(child, reason)

    def _fail(self, child: _Child, reason: str) -> None:
        if child.failure is not None or child.closing:
            return
        child.failure = reason  # from here every reader sees halted with this reason
        log.error("halt: %s (pid %d)", reason, child.pid)
        child.post_halt(reason)  # a stopped process that resumes halts before anything else
        child.kill()             # ... but it does not resume: it never drives a valve again
        child.receiver_done.wait(0.5)  # the cycles it had sent are logged before the halt row
        child.finalized = True
        for run_id in sorted(self._open_runs):
            self._close_run(child, run_id, reason)
        child.close_pipes()

    def _close_run(self, child: _Child, run_id: str, reason: str) -> None:
        """The run of a failed loop process ends halted: a halt row (valves zero) and its metrics."""
        from control_core.loop import CycleRecord
        from control_core.run_metrics import RunEnd

        with self._runs_lock:  # closed once, by whoever comes first
            if run_id not in self._open_runs:
                return
            self._open_runs.discard(run_id)
        zeros = np.zeros(6)
        metrics = {"status": "halted", "halt_reason": reason}
        end = RunEnd(run_id, "halted", metrics, reason)
        last = child.last_record
        if last is not None and last.run_id == run_id:
            rec = dataclasses.replace(last, cycle=last.cycle + 1, t=last.t + self.dt, state="halted",
                                      u=zeros, k=zeros.copy(), warnings=(), halt_reason=reason, run_end=end)
        else:  # accepted, but no cycle of it ran: the latest estimate
            snap = child.snapshot or {}
            p = snap.get("pose") or {}
            pose = np.array([p.get("x", 0.0), p.get("y", 0.0), p.get("z", 0.0), math.radians(p.get("alpha", 0.0)),
                             math.radians(p.get("beta", 0.0)), math.radians(p.get("gamma", 0.0))])
            xi = np.asarray(snap.get("xi", zeros), dtype=float)
            rec = CycleRecord(run_id=run_id, cycle=int(snap.get("cycle", 0)) + 1, t=0.0, state="halted",
                              r=xi.copy(), xi=xi, u=zeros, k=zeros.copy(), f=np.asarray(snap.get("f", zeros), float),
                              pose=pose, cond=float(snap.get("cond", 0.0)),
                              margins=np.asarray(snap.get("margins", np.zeros((6, 2))), float), pose_cmd=None,
                              halt_reason=reason, run_end=end)
        self._metrics_cache[run_id] = metrics
        if self.record_sink is not None:
            try:
                self.record_sink(rec)
            except Exception:
                log.exception("record sink failed")
        if self.on_run_end is not None:
            try:
                self.on_run_end(run_id, "halted", metrics)
            except Exception:
                log.exception("on_run_end failed")

    def _receive(self, child: _Child) -> None:
        try:
            while True:
                try:
                    batch, snap, status = child.tel.recv()
                except (EOFError, OSError):
                    return
                if child.finalized:
                    return
                child.snapshot = snap
                child.apply_status(status)
                for rec in batch:
                    self._forward(child, rec)
        finally:
            child.receiver_done.set()
            try:
                child.tel.close()
            except OSError:
                pass

    def _forward(self, child: _Child, rec) -> None:
        """One cycle record of the child to the sink; a run's terminal record carries its end."""
        child.last_record = rec
        end = rec.run_end
        if end is not None:
            self._metrics_cache[end.run_id] = end.metrics
        if rec.state in ("done", "halted"):
            self._open_runs.discard(rec.run_id)
        if self.record_sink is not None:
            try:
                self.record_sink(rec)
            except Exception:
                log.exception("record sink failed")
        if end is not None and self.on_run_end is not None:
            try:
                self.on_run_end(end.run_id, end.status, end.metrics)
            except Exception:
                log.exception("on_run_end failed")

    def _restart(self) -> None:
        """A new loop process in place of a failed one: same driver, payload and thresholds."""
        with self._restart_lock:
            old = self._child
            if old.failure is None:
                return
            self._halt_while_down = None
            old.kill()
            thresholds = old.status["thresholds"]
            try:
                child = self._spawn()
            except RuntimeError as exc:
                raise LoopUnavailable(f"{old.failure}; a new control loop process did not start: {exc}") from None
            try:
                self._call_child(child, "set_thresholds", thresholds["cond_halt"], thresholds["cond_rate_warn"])
            except Exception:
                child.closing = True
                child.kill()
                raise
            self._child = child
            log.info("control loop process %d replaces %d (%s)", child.pid, old.pid, old.failure)
        reason = self._halt_while_down
        if reason is not None:
            child.post_halt(reason)

    # ------------------------------------------------------------ commands
    def _unavailable(self, child: _Child) -> LoopUnavailable:
        return LoopUnavailable(f"the control loop is not running: {child.failure}; POST /api/halt/reset "
                               "starts a new one")

    def _call(self, name: str, *args, timeout: float = COMMAND_TIMEOUT_S):
        return self._call_child(self._child, name, *args, timeout=timeout)

    def _call_child(self, child: _Child, name: str, *args, timeout: float = COMMAND_TIMEOUT_S):
        deadline = time.monotonic() + timeout
        while not child.lock.acquire(timeout=SUPERVISE_PERIOD_S):
            if child.failure is not None:
                raise self._unavailable(child)
            if time.monotonic() > deadline:
                raise LoopUnavailable(f"the control loop process is busy: {name!r} not sent within {timeout} s")
        try:
            if child.failure is not None:
                raise self._unavailable(child)
            child.req += 1
            req_id = child.req
            try:
                child.cmd.send((req_id, name, args))
            except (OSError, ValueError):
                raise self._unavailable(child) if child.failure else LoopUnavailable(
                    "the control loop process does not take commands") from None
            while True:
                if child.failure is not None:
                    raise self._unavailable(child)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise LoopUnavailable(f"the control loop process did not answer {name!r} within {timeout} s")
                try:
                    if not child.cmd.poll(min(remaining, SUPERVISE_PERIOD_S)):
                        continue
                    got_id, kind, result, status = child.cmd.recv()
                except (EOFError, OSError, ValueError):
                    raise self._unavailable(child) if child.failure else LoopUnavailable(
                        "the control loop process closed its command pipe") from None
                child.apply_status(status)
                if got_id == req_id:
                    break
                # An answer to an earlier request that timed out: drop it, never mistake it for ours.
                log.warning("dropping a late answer of the loop process (request %d)", got_id)
        finally:
            child.lock.release()
        if kind == "ok":
            return result
        error, message = result[0], result[1]
        if error == "ParameterLimitError":
            from control_core.controllers import ParameterLimitError
            raise ParameterLimitError(result[2])
        if error == "StateError":
            from control_core.loop import StateError
            raise StateError(message)
        raise ValueError(message)

    # ------------------------------------------------------------ the LoopHandle interface
    @property
    def pid(self) -> int:
        """Process id of the current loop process."""
        return self._child.pid

    def halt_handles(self) -> dict | None:
        """What another process needs to post halts to the current loop process as `halt` does
        (server/halt_port.py): its shared halt fields and wake-up pipe, ``gen`` its pid; None
        while it is down."""
        child = self._child
        if child.failure is not None:
            return None
        ch = child.channel
        return {"gen": child.pid, "halt_seq": ch.halt_seq, "acked": ch.acked, "reasons": ch.reasons,
                "wake": child.wake, "slots": _Channel.SLOTS, "slot_bytes": _Channel.SLOT_BYTES}

    @property
    def failure(self) -> str | None:
        """Why the loop process is no longer running (died, stalled), or None while it runs."""
        return self._child.failure

    @property
    def state(self) -> str:
        child = self._child
        if child.failure is not None or child.halt_pending() is not None:
            return "halted"
        return child.status["state"]

    @property
    def halt_reason(self) -> str | None:
        child = self._child
        if child.failure is not None:
            return child.failure
        status = child.status
        pending = child.halt_pending()
        if pending is not None and status["state"] != "halted":
            return pending
        return status["halt_reason"]

    @property
    def run_id(self) -> str | None:
        run_id = self._child.status["run_id"]
        return run_id if run_id is not None else self._last_run_id

    @property
    def mode(self) -> str:
        return self._mode

    @property
    def payload(self):
        return self._payload

    def query(self) -> dict:
        """state, halt_reason, run_id, mode, thresholds, timing, payload (no round trip)."""
        return {"state": self.state, "halt_reason": self.halt_reason, "run_id": self.run_id, "mode": self._mode,
                "thresholds": self.thresholds(), "timing": self.timing(), "payload": self._payload}

    def start_run(self, spec) -> None:
        failure = self._child.failure
        if failure is not None:
            from control_core.loop import StateError
            raise StateError(f"a run can start only when idle or done; the console is halted ({failure})")
        self._open_runs.add(spec.run_id)
        try:
            self._call("start_run", spec)
        except LoopUnavailable:
            # The process failed with the run on its way: it ends halted with the failure's reason.
            child = self._child
            if child.finalized:
                self._close_run(child, spec.run_id, child.failure)
            raise
        except BaseException:
            self._open_runs.discard(spec.run_id)
            raise
        self._last_run_id = spec.run_id

    def halt(self, reason: str = "operator halt") -> None:
        """Emergency halt; never raises, never blocks: the request is in the child's shared memory
        when this returns, and ``state`` reads halted from then on. A failed loop is halted
        already; a halt during its restart is posted to the new process."""
        child = self._child
        if child.failure is None:
            child.post_halt(reason)
            return
        if self._halt_while_down is None:
            self._halt_while_down = reason
        current = self._child
        if current is not child and current.failure is None:  # the restart finished meanwhile
            current.post_halt(reason)

    def reset(self) -> None:
        """Clear a latched halt → idle; after a failure, start a new loop process (→ idle)."""
        if self._child.failure is not None:
            self._restart()
            return
        self._call("reset")

    def set_thresholds(self, cond_halt=None, cond_rate_warn=None) -> None:
        self._call("set_thresholds", cond_halt, cond_rate_warn)

    def thresholds(self) -> dict:
        return dict(self._child.status["thresholds"])

    def set_payload(self, payload) -> None:
        self._call("set_payload", payload)
        self._payload = payload

    def snapshot(self) -> dict:
        child = self._child
        snap = child.snapshot
        if snap is None:
            from control_core.loop import pose_to_dict
            zeros = [0.0] * 6
            snap = {"t": 0.0, "state": child.status["state"], "xi": zeros, "r": zeros, "u": zeros, "k": zeros,
                    "f": zeros, "pose": pose_to_dict([0, 0, 0, 0, 0, 0]), "cond": 0.0, "warnings": [],
                    "loop": {"period_ms": 0.0, "jitter_ms_p99": 0.0, "overruns": 0}, "halt_reason": None}
        if child.failure is not None:
            zeros = [0.0] * 6
            snap = dict(snap, state="halted", halt_reason=child.failure, u=zeros, k=zeros)
        return snap

    # Operating modes: the same calls on the loop in the child process.
    def park(self) -> None:
        self._call("park")

    def engage(self) -> None:
        self._call("engage")

    def move(self, pose, speed_scale: float = 1.0) -> None:
        self._call("move", pose, speed_scale)

    def stream_start(self, controller: str = "computed_force", gain=None, tau=None, source=None) -> None:
        self._call("stream_start", controller, gain, tau, source)

    def stream_accept(self, source=None):
        return self._call("stream_accept", source)

    def stream_stop(self) -> None:
        self._call("stream_stop")

    def stream_target(self, pose, source: str = "") -> dict:
        return self._call("stream_target", pose, source, timeout=1.0)

    def stream_dropped(self, count: int = 1) -> None:
        self._call("stream_dropped", count, timeout=1.0)

    def timing(self) -> dict:
        timing = self._child.status["timing"]
        if timing is None:
            period = self.dt * 1e3
            return {"period_ms": period, "jitter_ms_p50": 0.0, "jitter_ms_p99": 0.0, "jitter_ms_max": 0.0,
                    "overruns": 0, "cycles": 0}
        return dict(timing)

    def run_metrics(self, run_id: str) -> dict | None:
        if run_id in self._metrics_cache:
            return self._metrics_cache[run_id]
        if self._child.failure is not None:
            return None
        try:
            return self._call("run_metrics", run_id, timeout=1.0)
        except LoopUnavailable:
            return None

    def start(self) -> None:
        """Nothing to do: the loop process cycles from its spawn (`LoopHandle.start`)."""

    def close(self, timeout: float = 5.0) -> None:
        """Stop the loop (valves safe) and the process."""
        self._closing = True
        child = self._child
        child.closing = True
        if child.proc.is_alive() and child.failure is None:
            try:
                self._call_child(child, "stop", timeout=timeout)
            except Exception:
                pass
            child.proc.join(timeout)
        if child.proc.is_alive():
            child.proc.terminate()
            child.proc.join(timeout)
        if child.failure is None:
            child.failure = "the control loop was stopped"
        child.close_pipes()
