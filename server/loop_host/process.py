"""The control loop in its own process, behind the loop-handle interface, supervised.

Why: in one process, the web server's threads cost a 100 Hz loop 2-3 ms of GIL jitter; in its
own process the loop keeps its deadlines whatever the server does. The parent (the console
server) and the child (the loop, `server.loop_host.child`) share:

- a halt channel in shared memory (`server.loop_host.shared_state.HaltChannel`): a halt
  sequence number and the reason of each request, plus a wake-up pipe. ``halt()`` writes the
  reason, bumps the number and writes one byte without blocking, then returns: no lock to wait
  for, no answer to wait for. In the child a watcher thread woken by that byte calls
  ``ControlLoop.halt`` at once (driver.safe()), and the loop's driver, wrapped, looks at the
  number at the top of every cycle, so the halt is latched within the cycle even if the watcher
  has not run yet;
- a heartbeat in the same shared memory: the time of the last cycle's start, written by the
  loop thread itself;
- commands (parent → child, request/response): the loop's commands as declared in
  `control_core.runtime.commands` (each a proxy method here, `server.loop_host.commands`), and stop;
- telemetry (child → parent, one batch every control period, at most one every 10 ms): the cycle
  records of the run (for the log), the latest telemetry frame (a run's end rides on its
  terminal record) and the loop's status (state, halt reason, run, thresholds, timing). Every read of the state in the
  parent comes from there: no read ever waits for the child.

Supervision (`server.loop_host.supervisor`): a thread of the parent watches the child. A child
that exits ("control loop process died (exit -9)") or whose heartbeat stops for
`STALL_TIMEOUT_S` ("control loop stalled for 1.0 s") is a halt with that reason: the halt is
posted (a stopped process that resumes halts first thing), the child is killed (it never drives
a valve again), the run it had is closed as halted with the reason (its log ends with a halt
row, valves zero), the telemetry shows halted with zero valves, and every command answers
`LoopUnavailable` (503 at the edge) until ``reset()`` starts a new loop process with the same
driver, payload and thresholds. On the hardware the I/O unit's watchdog zeroes the valves
within its timeout of the last command.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import multiprocessing as mp
import os
import threading
import time
from typing import Callable

import numpy as np

from .child import child_main, spec_url
from .commands import CommandProxies
from .shared_state import HaltChannel, wake
from .supervisor import ProcessWatch, StartFailed, kill, queue_ready, start_process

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
#: A new loop process must report ready within this, s.
START_TIMEOUT_S = 60.0


class LoopUnavailable(RuntimeError):
    """The control loop process is dead, stalled, being restarted or not answering (HTTP 503)."""


def _raise_remote(result) -> None:
    """The loop's error of an answer, raised here with its type (ParameterLimitError with its
    items, StateError; anything else as ValueError)."""
    error, message = result[0], result[1]
    if error == "ParameterLimitError":
        from control_core.control.laws import ParameterLimitError
        raise ParameterLimitError(result[2])
    if error == "StateError":
        from control_core.runtime.loop import StateError
        raise StateError(message)
    raise ValueError(message)


class _Child:
    """One loop process and the parent's ends of its channels."""

    def __init__(self, proc, cmd, tel, wake_conn, channel: HaltChannel, status: dict) -> None:
        self.proc = proc
        self.pid = proc.pid
        self.cmd = cmd
        self.tel = tel
        self.wake = wake_conn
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
                seq = self.channel.post(reason, acked=self.status["halt_seq"])
                self.halt_reasons[seq] = reason
                self.halt_sent = seq
            finally:
                self._post_lock.release()
        wake(self.wake)

    def halt_pending(self) -> str | None:
        """The reason of the first halt the child has not acknowledged yet, else None (halts
        posted by another process, the halt port's listener, count too: read in shared memory)."""
        acked = self.status["halt_seq"]
        if max(self.halt_sent, self.channel.halt_seq.value) > acked:
            return self.halt_reasons.get(acked + 1) or self.channel.reason(acked + 1)
        return None

    def unavailable(self) -> LoopUnavailable:
        return LoopUnavailable(f"the control loop is not running: {self.failure}; POST /api/halt/reset "
                               "starts a new one")

    def call(self, name: str, kwargs: dict, timeout: float):
        """Send one command and wait for its answer (LoopUnavailable when the process fails, is
        busy or does not answer within ``timeout`` s); the loop's error raised with its type."""
        deadline = time.monotonic() + timeout
        while not self.lock.acquire(timeout=SUPERVISE_PERIOD_S):
            if self.failure is not None:
                raise self.unavailable()
            if time.monotonic() > deadline:
                raise LoopUnavailable(f"the control loop process is busy: {name!r} not sent within {timeout} s")
        try:
            kind, result = self._exchange(name, kwargs, deadline, timeout)
        finally:
            self.lock.release()
        if kind == "ok":
            return result
        _raise_remote(result)

    def _exchange(self, name: str, kwargs: dict, deadline: float, timeout: float) -> tuple:
        if self.failure is not None:
            raise self.unavailable()
        self.req += 1
        req_id = self.req
        try:
            self.cmd.send((req_id, name, kwargs))
        except (OSError, ValueError):
            raise self.unavailable() if self.failure else LoopUnavailable(
                "the control loop process does not take commands") from None
        while True:
            if self.failure is not None:
                raise self.unavailable()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LoopUnavailable(f"the control loop process did not answer {name!r} within {timeout} s")
            try:
                if not self.cmd.poll(min(remaining, SUPERVISE_PERIOD_S)):
                    continue
                got_id, kind, result, status = self.cmd.recv()
            except (EOFError, OSError, ValueError):
                raise self.unavailable() if self.failure else LoopUnavailable(
                    "the control loop process closed its command pipe") from None
            self.apply_status(status)
            if got_id == req_id:
                return kind, result
            # An answer to an earlier request that timed out: drop it, never mistake it for ours.
            log.warning("dropping a late answer of the loop process (request %d)", got_id)

    def kill(self) -> None:
        kill(self.proc)

    def close_pipes(self) -> None:
        for conn in (self.cmd, self.wake):
            try:
                conn.close()
            except OSError:
                pass
class LoopProcess(CommandProxies):
    """The process variant of `server.loop_host.handle.LoopHandle`: a proxy of the `ControlLoop` that
    runs in a supervised child process (spawned, and cycling, from construction).

    driver_spec : {"url": a driver registry URL (sim:ideal, udp://host:port, modbus-tcp://...),
    "initial_pose": array | None}; or, for the simulator, {"kind": "simulator", "plant": "ideal" |
    "realistic", "seed": int | None}.
    speed : simulated seconds per wall second (simulator only; 1 = real time).
    stall_timeout_s : a heartbeat older than this (s) is a stalled loop: a halt.
    loop_class : the `ControlLoop` class the child runs (importable by name: it crosses to a
        ``spawn`` process), by default ControlLoop itself.

    Every command declared in `control_core.runtime.commands` is a method (a proxy that sends it to the
    child and waits for its answer); the few with more to do on this side are written out below.
    """

    def __init__(self, cfg, driver_spec: dict, payload=None, record_sink: Callable | None = None,
                 speed: float = 1.0, rt_priority: int = 0, stall_timeout_s: float = STALL_TIMEOUT_S,
                 loop_class: type | None = None):
        from control_core.runtime.loop import ControlLoop
        from control_core.model.statics import Payload

        if loop_class is not None and not (isinstance(loop_class, type) and issubclass(loop_class, ControlLoop)):
            raise ValueError(f"loop_class must be a subclass of control_core.runtime.loop.ControlLoop, got {loop_class!r}")
        self.cfg = cfg
        self.dt = 1.0 / cfg.control.rate_hz
        self.record_sink = record_sink
        self.on_run_end: Callable[[str, str, dict], None] | None = None
        self.stall_timeout_s = float(stall_timeout_s)
        self._driver_spec = dict(driver_spec)
        self._speed = speed
        self._rt_priority = rt_priority
        self._loop_class = loop_class
        self._payload = payload or Payload()
        self._calibration: dict = {"values": None, "calibration_id": None}   # in force, replayed on a restart
        from control_core.hardware.registry import driver_mode
        self._mode = driver_mode(spec_url(driver_spec))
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
        wake_child, wake_conn = ctx.Pipe(duplex=False)
        channel = HaltChannel(ctx)
        ready = ctx.Queue()
        args = (self.cfg, self._driver_spec, self._payload, child_cmd, tel_child, wake_child, channel, self._speed,
                ready, self._rt_priority, self._loop_class)
        try:
            proc = start_process(ctx, child_main, args, "stewart-loop", queue_ready(ready), START_TIMEOUT_S,
                                 poll_s=0.1)
        except StartFailed as exc:
            for conn in (cmd, tel, wake_conn):
                conn.close()
            raise RuntimeError(f"the control loop process failed to start: {exc}") from None
        finally:
            # The child holds its own copies: without ours, a dead child reads as EOF at once.
            for conn in (child_cmd, tel_child, wake_child):
                conn.close()
            ready.close()
        os.set_blocking(wake_conn.fileno(), False)
        channel.heartbeat.value = max(channel.heartbeat.value, time.monotonic())
        initial = {"stamp": 0, "halt_seq": 0, "state": "idle", "halt_reason": None, "run_id": None,
                   "thresholds": {"cond_halt": self.cfg.safety.cond_halt,
                                  "cond_rate_warn": self.cfg.safety.cond_rate_warn},
                   "timing": None}
        child = _Child(proc, cmd, tel, wake_conn, channel, initial)
        threading.Thread(target=self._receive, args=(child,), name="loop-telemetry", daemon=True).start()
        threading.Thread(target=self._supervise, args=(child,), name="loop-supervisor", daemon=True).start()
        log.info("control loop process %d started", proc.pid)
        return child

    def _supervise(self, child: _Child) -> None:
        """Watch one child until it is stopped or fails: exit → died, no heartbeat → stalled."""
        watch = ProcessWatch(child.proc, child.channel.heartbeat, self.stall_timeout_s, beats=child.channel.cycles,
                             arm_after_beats=ARM_AFTER_CYCLES, arm_after_s=ARM_AFTER_S)
        while True:
            watch.wait(SUPERVISE_PERIOD_S)
            if child.closing or child.failure is not None:
                return
            failure = watch.check()
            if failure is not None:
                break
        if failure.kind == "died":
            reason = f"control loop process died (exit {failure.exitcode})"
        else:
            reason = f"control loop stalled for {failure.gap:.1f} s"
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
        from control_core.runtime.loop import CycleRecord
        from control_core.runtime.metrics import RunEnd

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
        """A new loop process in place of a failed one: same driver, payload, thresholds and calibration."""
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
                child.call("set_thresholds", {"cond_halt": thresholds["cond_halt"],
                                              "cond_rate_warn": thresholds["cond_rate_warn"]}, COMMAND_TIMEOUT_S)
                if self._calibration["calibration_id"] is not None:
                    child.call("set_calibration", dict(self._calibration), COMMAND_TIMEOUT_S)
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
    def _command(self, name: str, kwargs: dict, timeout: float | None = None):
        """One command of the loop on the current loop process (`CommandProxies`)."""
        return self._child.call(name, kwargs, COMMAND_TIMEOUT_S if timeout is None else timeout)

    # ------------------------------------------------------------ the LoopHandle interface
    @property
    def pid(self) -> int:
        """Process id of the current loop process."""
        return self._child.pid

    def halt_handles(self) -> dict | None:
        """What another process needs to post halts to the current loop process as `halt` does
        (server/halt/port.py): its `HaltChannel` and wake-up pipe, ``gen`` its pid; None
        while it is down."""
        child = self._child
        if child.failure is not None:
            return None
        return {"gen": child.pid, "channel": child.channel, "wake": child.wake}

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
            from control_core.runtime.loop import StateError
            raise StateError(f"a run can start only when idle or done; the console is halted ({failure})")
        self._open_runs.add(spec.run_id)
        try:
            self._command("start_run", {"spec": spec})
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

    def reset(self) -> int | None:
        """Clear a latched halt → idle; after a failure, start a new loop process (→ idle). The
        loop's cycle count at the reset (`Loop.reset`); None for a new process (its cycles count afresh)."""
        if self._child.failure is not None:
            self._restart()
            return None
        return self._command("reset", {})

    def thresholds(self) -> dict:
        return dict(self._child.status["thresholds"])

    def set_payload(self, payload) -> None:
        self._command("set_payload", {"payload": payload})
        self._payload = payload

    def set_calibration(self, values: dict | None = None, calibration_id: str | None = None) -> None:
        self._command("set_calibration", {"values": values, "calibration_id": calibration_id})
        self._calibration = {"values": values, "calibration_id": calibration_id}

    def snapshot(self) -> dict:
        child = self._child
        snap = child.snapshot
        if snap is None:
            from control_core.runtime.loop import pose_to_dict
            zeros = [0.0] * 6
            snap = {"t": 0.0, "state": child.status["state"], "xi": zeros, "r": zeros, "u": zeros, "k": zeros,
                    "f": zeros, "pose": pose_to_dict([0, 0, 0, 0, 0, 0]), "cond": 0.0, "warnings": [],
                    "loop": {"period_ms": 0.0, "jitter_ms_p99": 0.0, "overruns": 0}, "halt_reason": None}
        if child.failure is not None:
            zeros = [0.0] * 6
            snap = dict(snap, state="halted", halt_reason=child.failure, u=zeros, k=zeros)
        return snap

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
            return self._command("run_metrics", {"run_id": run_id}, 1.0)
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
                child.call("stop", {}, timeout)
            except Exception:
                pass
            child.proc.join(timeout)
        if child.proc.is_alive():
            child.proc.terminate()
            child.proc.join(timeout)
        if child.failure is None:
            child.failure = "the control loop was stopped"
        child.close_pipes()
