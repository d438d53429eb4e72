"""The control loop in its own process, behind the same interface as ControlLoop.

Why: in one process, the web server's threads cost a 100 Hz loop 2-3 ms of GIL jitter (issue 4);
in its own process the loop keeps its deadlines whatever the server does. The parent talks to it
through two pipes:

- commands (parent → child, request/response): start_run, halt, reset, set_thresholds,
  set_payload, and queries (state, thresholds, timing, run metrics);
- telemetry (child → parent, one batch every control period): the cycle records of the run (for
  the log), the latest snapshot, and run-end events.

A halt is also one command: the child calls ``ControlLoop.halt`` (driver.safe() at once) and
answers only then, so ``halt()`` returning means the valves were zeroed and the halt latched.
If the child dies, every call raises and the parent reports the console as halted.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import sys
import threading
import time
from collections import deque
from typing import Callable

log = logging.getLogger(__name__)

_ERRORS = {"StateError", "ValueError", "ControlCoreError", "PayloadError", "TrajectoryError"}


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


def _child_main(cfg, driver_spec, payload, cmd_conn, tel_conn, speed: float, ready, rt_priority: int = 0) -> None:
    """Entry point of the loop process."""
    sys.setswitchinterval(0.0005)  # the loop thread gets the GIL back quickly from the helpers
    from control_core.loop import ControlLoop, StateError

    try:
        driver = _build_driver(cfg, driver_spec, payload)
        pending: deque = deque()
        events: deque = deque()
        loop = ControlLoop(cfg, driver, payload, record_sink=pending.append)
        loop.on_run_end = lambda run_id, status, metrics: events.append((run_id, status, metrics))
    except Exception as exc:  # report the failure to the parent instead of dying silently
        ready.put(f"{type(exc).__name__}: {exc}")
        return
    ready.put("ok")
    stop = threading.Event()

    def publisher() -> None:
        period = loop.dt
        while not stop.is_set():
            time.sleep(period)
            batch = []
            while pending:
                batch.append(pending.popleft())
            ev = []
            while events:
                ev.append(events.popleft())
            try:
                tel_conn.send((batch, loop.snapshot(), ev, loop.state, loop.halt_reason, loop.run_id))
            except (BrokenPipeError, EOFError, OSError):
                stop.set()
                loop.halt("console server disconnected")
                return

    def commands() -> None:
        while not stop.is_set():
            try:
                if not cmd_conn.poll(0.2):
                    continue
                req_id, name, args = cmd_conn.recv()
            except (EOFError, OSError):
                loop.halt("console server disconnected")
                stop.set()
                return
            try:
                if name == "stop":
                    stop.set()
                    cmd_conn.send((req_id, "ok", None))
                    return
                if name == "query":
                    result = {"state": loop.state, "halt_reason": loop.halt_reason, "run_id": loop.run_id,
                              "mode": loop.mode, "thresholds": loop.thresholds(), "timing": loop.timing(),
                              "payload": loop.payload}
                elif name == "run_metrics":
                    result = loop.run_metrics(*args)
                elif name == "set_payload":
                    # On the simulator the payload in force is also what sits on the simulated platform.
                    loop.set_payload(*args)
                    if hasattr(driver, "set_payload"):
                        driver.set_payload(*args)
                    result = None
                else:
                    result = getattr(loop, name)(*args)
                cmd_conn.send((req_id, "ok", result))
            except (StateError, ValueError) as exc:
                cmd_conn.send((req_id, "error", (type(exc).__name__, str(exc))))
            except Exception as exc:
                log.exception("loop command %s failed", name)
                cmd_conn.send((req_id, "error", (type(exc).__name__, str(exc))))

    threads = [threading.Thread(target=publisher, daemon=True), threading.Thread(target=commands, daemon=True)]
    for t in threads:
        t.start()
    # Simulated time faster than real time: the same cycles on a shorter wall period.
    wall_period = loop.dt / speed if driver.mode == "simulator" and speed > 0 else loop.dt
    if rt_priority > 0:
        from .runtime import set_realtime_priority
        set_realtime_priority(rt_priority)  # this (the loop's) thread only; the helpers stay normal
    try:
        loop.run_realtime(stop, period=wall_period)
    finally:
        stop.set()
        driver.close()


class LoopProcess:
    """Proxy with ControlLoop's interface; the loop runs in a child process.

    driver_spec : {"url": a driver registry URL (sim:ideal, udp://host:port, modbus-tcp://...),
    "initial_pose": array | None}; or, for the simulator, {"kind": "simulator", "plant": "ideal" |
    "realistic", "seed": int | None}.
    speed : simulated seconds per wall second (simulator only; 1 = real time).
    """

    def __init__(self, cfg, driver_spec: dict, payload=None, record_sink: Callable | None = None,
                 speed: float = 1.0, rt_priority: int = 0):
        from control_core.statics import Payload

        self.cfg = cfg
        self.dt = 1.0 / cfg.control.rate_hz
        self.record_sink = record_sink
        self.on_run_end: Callable[[str, str, dict], None] | None = None
        self._payload = payload or Payload()
        from control_core.drivers.registry import driver_mode
        self._mode = driver_mode(_spec_url(driver_spec))
        ctx = mp.get_context("spawn")
        self._cmd, child_cmd = ctx.Pipe()
        tel_parent, tel_child = ctx.Pipe(duplex=False)
        self._tel = tel_parent
        ready = ctx.Queue()
        self._proc = ctx.Process(target=_child_main, name="stewart-loop",
                                 args=(cfg, driver_spec, self._payload, child_cmd, tel_child, speed, ready,
                                       rt_priority),
                                 daemon=True)
        self._proc.start()
        status = ready.get(timeout=60)
        if status != "ok":
            self._proc.join(5)
            raise RuntimeError(f"the control loop process failed to start: {status}")
        self._lock = threading.Lock()
        self._req = 0
        self._snapshot: dict | None = None
        self._state = ("idle", None, None)
        self._dead = False
        self._metrics_cache: dict[str, dict] = {}
        self._receiver = threading.Thread(target=self._receive, name="loop-telemetry", daemon=True)
        self._receiver.start()

    # ------------------------------------------------------------ plumbing
    def _call(self, name: str, *args, timeout: float = 5.0):
        if self._dead or not self._proc.is_alive():
            self._dead = True
            raise RuntimeError("the control loop process is not running")
        with self._lock:
            self._req += 1
            req_id = self._req
            self._cmd.send((req_id, name, args))
            deadline = time.monotonic() + timeout
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._cmd.poll(remaining):
                    raise RuntimeError(f"the control loop process did not answer {name!r} within {timeout} s")
                got_id, status, result = self._cmd.recv()
                if got_id == req_id:
                    break
                # An answer to an earlier request that timed out: drop it, never mistake it for ours.
                log.warning("dropping a late answer of the loop process (request %d)", got_id)
        if status == "ok":
            return result
        kind, message = result
        if kind == "StateError":
            from control_core.loop import StateError
            raise StateError(message)
        raise ValueError(message)

    def _receive(self) -> None:
        while True:
            try:
                batch, snap, events, state, reason, run_id = self._tel.recv()
            except (EOFError, OSError):
                self._dead = True
                return
            self._snapshot = snap
            self._state = (state, reason, run_id)
            if self.record_sink is not None:
                for rec in batch:
                    try:
                        self.record_sink(rec)
                    except Exception:
                        log.exception("record sink failed")
            for run_id_, status, metrics in events:
                self._metrics_cache[run_id_] = metrics
                if self.on_run_end is not None:
                    try:
                        self.on_run_end(run_id_, status, metrics)
                    except Exception:
                        log.exception("on_run_end failed")

    # ------------------------------------------------------------ the ControlLoop interface
    @property
    def state(self) -> str:
        if self._dead:
            return "halted"
        return self._call("query")["state"]

    @property
    def halt_reason(self) -> str | None:
        if self._dead:
            return "the control loop process died"
        return self._call("query")["halt_reason"]

    @property
    def run_id(self) -> str | None:
        return None if self._dead else self._call("query")["run_id"]

    @property
    def mode(self) -> str:
        return self._mode

    @property
    def payload(self):
        return self._payload

    def query(self) -> dict:
        """state, halt_reason, run_id, mode, thresholds, timing in one round trip."""
        return self._call("query")

    def start_run(self, spec) -> None:
        self._call("start_run", spec)

    def halt(self, reason: str = "operator halt") -> None:
        """Halt; never raises. If the loop process cannot be reached it is treated as dead: the
        console reports halted, and on hardware the I/O unit's watchdog zeroes the valves within
        50 ms of the last command."""
        try:
            self._call("halt", reason, timeout=2.0)
        except RuntimeError:
            log.error("halt: the control loop process does not answer; treating it as dead")
            self._dead = True

    def reset(self) -> None:
        self._call("reset")

    def set_thresholds(self, cond_halt=None, cond_rate_warn=None) -> None:
        self._call("set_thresholds", cond_halt, cond_rate_warn)

    def thresholds(self) -> dict:
        return self._call("query")["thresholds"]

    def set_payload(self, payload) -> None:
        self._call("set_payload", payload)
        self._payload = payload

    def snapshot(self) -> dict:
        snap = self._snapshot
        if snap is None:
            from control_core.loop import pose_to_dict
            zeros = [0.0] * 6
            return {"t": 0.0, "state": "idle", "xi": zeros, "r": zeros, "u": zeros, "k": zeros, "f": zeros,
                    "pose": pose_to_dict([0, 0, 0, 0, 0, 0]), "cond": 0.0, "warnings": [],
                    "loop": {"period_ms": 0.0, "jitter_ms_p99": 0.0, "overruns": 0}}
        if self._dead:
            snap = dict(snap, state="halted", halt_reason="the control loop process died")
        return snap

    def timing(self) -> dict:
        return self._call("query")["timing"]

    def run_metrics(self, run_id: str) -> dict | None:
        if run_id in self._metrics_cache:
            return self._metrics_cache[run_id]
        return self._call("run_metrics", run_id)

    def close(self, timeout: float = 5.0) -> None:
        """Stop the loop (valves safe) and the process."""
        if self._proc.is_alive():
            try:
                self._call("stop", timeout=timeout)
            except Exception:
                pass
            self._proc.join(timeout)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout)
        self._dead = True
