"""The real-time control loop (docs/SPEC.md sections 8-10, Fig. 4): read → estimate → monitor → control → write.

One cycle, in the paper's order: read the frame and convert volts → the sensor rules
(control_core.safety.rules) → the pose (control_core.control.estimator: gyro integration (37), full FK or a
fusion; position by half-FK (9)-(16)) → static forces and cond(D) (31) and the statics rules →
the active controller (its transitions through control_core.runtime.states) → reference r_i(t) → gains
(control_core.control.laws, eq. (46)) → u_i = k_i (r_i − ξ_i) (45) → saturation → write. The run's metrics accumulate in control_core.runtime.metrics; the schedule and its timing are
control_core.runtime.scheduler.

Every motion that is not the trajectory itself — park, engage, move, a run's homing, streaming —
is one online jerk-limited generator (control_core.planning.generator) computed each cycle
(control_core.runtime.controllers.path).

What stays here: the lock (state changes and the valve write), the halt latch, the cycle
pipeline (control_core.runtime.pipeline) and ONE active controller
(control_core.runtime.controllers: a run, park, engage/move/hold, stream) in its slot
(control_core.runtime.slot, with the mode session), and the record (control_core.runtime.recorder).
Faults of the loop itself: a cycle that starts more than ``safety.stall_s`` late (the loop was
stalled) halts an active run and is counted in any other state; an exception inside a cycle
halts once with its cause named (its traceback logged once, repeats summarised at most every
``LOG_REPEAT_S``), the halt cycle is logged with the valves zero, and ``reset()`` asks the
driver to ``recover()`` before it returns to ``idle``.

The loop never touches a device except through :class:`~control_core.hardware.interface.Driver`.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from typing import Callable

import numpy as np

from ..config import Config
from ..control.laws import CONTROLLERS, build_controller, check_name, check_parameters
from ..hardware.interface import Driver
from ..control.estimator import PoseEstimator
from ..model.geometry import Geometry
from .modes import canonical_source, pose_from_config
from ..safety.rules import CycleData
from ..planning.generator import Envelope
from ..planning.reference import TrajectoryReference
from .records import LOG_COLUMNS, POSE_NAMES, CycleRecord, LoopStatus, RunSpec, pose_from_dict, pose_to_dict
from .controllers import Command, ControllerContext, CycleInput
from .controllers.base import default_tau_at, rest, run_law
from .latch import HaltLatch
from .pipeline import Pipeline
from .recorder import Recorder
from .slot import ControllerSlot, PendingRun
from .scheduler import LOG_REPEAT_S, Scheduler, Timing
from .states import (ACTIVE_STATES, MOTION_STATES, RUN_STATES, RUN_STATUSES, START_STATES, STATES,
                     STREAM_START_STATES, TRACKING_STATES, Event, StateError, StateMachine)
from ..model.statics import Payload, StaticsModel

__all__ = ["ControlLoop", "RunSpec", "CycleRecord", "LoopStatus", "StateError", "STATES", "RUN_STATES",
           "MOTION_STATES", "ACTIVE_STATES", "START_STATES", "STREAM_START_STATES", "TRACKING_STATES",
           "RUN_STATUSES", "CONTROLLERS", "LOG_COLUMNS", "POSE_NAMES",
           "GYRO_AXES", "LOG_REPEAT_S", "pose_to_dict", "pose_from_dict", "default_tau", "default_tau_at"]

log = logging.getLogger(__name__)

GYRO_AXES = "PQR"


def default_tau(cfg: Config, geom: Geometry, trajectory, payload: Payload, link_model=None) -> float:
    """Default τ of the computed-force controller, eq. (49), s (docs/API.md, POST /api/runs).

    k* = cfg.control.k_star and f* the static link force at [0, 0, z_mid, 0, 0, 0] with the
    payload's total weight moved to O_P (the paper's balanced calibration), z_mid the middle of
    the trajectory's z range; with a calibration's link model, the largest τ_i of its links
    (docs/SPEC.md section 12b).
    """
    z = trajectory.poses[:, 2]
    return default_tau_at(cfg, geom, 0.5 * (float(z.min()) + float(z.max())), payload, link_model)


def check_thresholds(cond_halt, cond_rate_warn) -> None:
    """ValueError naming the threshold unless each given one is a finite number above its floor."""
    for name, v, lo in (("cond_halt", cond_halt, 1.0), ("cond_rate_warn", cond_rate_warn, 0.0)):
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
            raise ValueError(f"{name} must be a finite number > {lo}, got {v!r}")


def _zeros_at_rest() -> Command:
    """The command with no controller active: valves, gains and reference zero (shared, read-only)."""
    cmd = rest()
    for a in (cmd.r, cmd.k, cmd.u):
        a.setflags(write=False)
    return cmd


_REST = _zeros_at_rest()


class CalibrationCommand:
    """The loop's command on the calibration in force (docs/SPEC.md section 12b), a part of
    :class:`ControlLoop` (its lock and controller slot)."""

    def set_calibration(self, values: dict | None = None, calibration_id: str | None = None) -> None:
        """The link model's values (document names) and the calibration's id; None for both: the
        nominal model. :meth:`ControllerSlot.use_calibration` says when it may change and why not."""
        with self._lock:
            self._slot.use_calibration(values, calibration_id)


class ControlLoop(CalibrationCommand):
    """The loop over one driver: the lock, the halt latch, the cycle pipeline and ONE active controller.
    Thread-safe: start_run, halt, reset, set_*, the operating modes, status, timing; the rest: the loop's thread."""

    def __init__(self, cfg: Config, driver: Driver, payload: Payload | None = None,
                 record_sink: Callable[[CycleRecord], None] | None = None):
        self.cfg, self.driver = cfg, driver
        self.geom = Geometry.from_config(cfg)
        self.dt = 1.0 / cfg.control.rate_hz
        self.record_sink = record_sink
        self.on_run_end: Callable[[str, str, dict], None] | None = None   # (run id, status, metrics) at a run's end
        self._lock = threading.RLock()     # guards state changes and the write of valves
        self._sm = StateMachine()
        self._latch = HaltLatch(self._sm)
        self.estimator = PoseEstimator(cfg, self.geom, self.dt)
        self._timing = Timing()
        self.scheduler = Scheduler(self.dt, self._timing)
        statics = StaticsModel.build(cfg, self.geom, payload := payload or Payload())
        self._pipe = Pipeline(cfg, driver, self.estimator, self.scheduler, self._timing, statics, self.dt)
        self._ctx = ControllerContext(cfg, self.geom, self.dt, self._sm, self.estimator, self._timing, payload,
                                      Envelope(cfg, self.geom, statics, self.dt, cfg.envelope_cond_limit()),
                                      clock=lambda: self._cycle * self.dt)  # stepped: the cycles' own time
        self._slot = ControllerSlot(self._ctx, self._latch)
        self._rec = Recorder(self, self._slot, self._latch, self._timing, self.dt)
        self._cycle, self._data, self._input = 0, CycleData(), CycleInput(0, None, None, None)

    @property
    def state(self) -> str:
        """The console state; "halted" as soon as halt() returned (latched before the next cycle)."""
        return self._latch.state

    @property
    def halt_reason(self) -> str | None:
        return self._latch.current_reason

    @property
    def run_id(self) -> str | None:
        """The current run, else the one starting, else the last one (None before any run)."""
        return self._slot.run_id

    @property
    def mode(self) -> str:
        return self.driver.mode

    @property
    def payload(self) -> Payload:
        return self._ctx.payload

    def thresholds(self) -> dict:
        rules = self._pipe.rules
        return {"cond_halt": rules.cond_halt.halt, "cond_rate_warn": rules.cond_rate.warn}

    @property
    def envelope_cond_limit(self) -> float:
        """The on-line envelope's cond(D) limit in force (under the halt threshold in force)."""
        return self._ctx.envelope.cond_limit

    def set_thresholds(self, cond_halt: float | None = None, cond_rate_warn: float | None = None) -> None:
        """The on-line halt threshold on cond(D) and the warning rate (1/s), from the next cycle (the envelope follows)."""
        check_thresholds(cond_halt, cond_rate_warn)
        with self._lock:
            if cond_halt is not None:
                self._pipe.rules.cond_halt.halt = float(cond_halt)
                self._ctx.envelope.cond_limit = self.cfg.envelope_cond_limit(cond_halt)
            if cond_rate_warn is not None:
                self._pipe.rules.cond_rate.warn = float(cond_rate_warn)

    def set_payload(self, payload: Payload) -> None:
        """The payload in force for the loop's statics; refused while a run is active."""
        with self._lock:
            if self._sm.state in ACTIVE_STATES or self._slot.pending_run is not None:
                raise StateError(f"cannot change the payload while a run is {self._sm.state}")
            self._pipe.statics = self._ctx.use_payload(payload, self._pipe.rules.cond_halt.halt)

    def start_run(self, spec: RunSpec) -> None:
        """Accept a run: initial_test → homing → running → done. StateError unless idle/done (`run_law`)."""
        law = run_law(self._ctx, spec)
        reference = TrajectoryReference(  # computed here, not in the control cycle
            spec.trajectory, self.geom, self._ctx.retracted, self.dt, rates=spec.feedforward)
        with self._lock:
            self._slot.accept_run(PendingRun(spec, law, reference))

    def halt(self, reason: str = "operator halt") -> None:
        """Emergency halt: valves to zero at once (driver.safe()), latched; the loop logs the halt cycle next."""
        with self._lock:
            self._latch.ask(reason)
            self._slot.pending = None if self._slot.pending_run is not None else self._slot.pending
            try:
                self.driver.safe()
            except Exception:  # a dead link must not stop the halt from latching
                log.exception("driver.safe() failed during halt")

    def reset(self) -> int:
        """Clear a latched halt → idle (StateError when not halted, or says why the driver cannot ``recover()``);
        estimate and rules afresh. Returns the cycle count: records of later cycles follow the reset."""
        with self._lock:
            latch, slot, rec = self._latch, self._slot, self._rec
            latch.check_reset(self.driver)
            slot.clear(self._cycle, rec)
            self._sm.fire(Event.RESET)
            latch.clear()
            self._pipe.rules.reset()
            self.estimator.reset()
            return self._cycle

    def park(self, feedforward: bool = True) -> None:
        """Move to the park pose (``motion.park_pose``) → ``parking`` → ``parked`` (valves zero)."""
        with self._lock:
            self._slot.start_motion("park", pose_from_config(self.cfg.motion.park_pose), 1.0, "to the park pose",
                                    self._cycle, self._rec.latest, self.record_sink, feedforward)

    def engage(self, feedforward: bool = True) -> None:
        """Move to the neutral pose (``motion.neutral_pose``) → ``moving`` → ``holding``."""
        with self._lock:
            self._slot.start_motion("engage", pose_from_config(self.cfg.motion.neutral_pose), 1.0,
                                    "to the neutral pose", self._cycle, self._rec.latest, self.record_sink, feedforward)

    def move(self, pose: np.ndarray, speed_scale: float = 1.0, feedforward: bool = True) -> None:
        """Move to ``pose`` (cm, rad) at ``speed_scale`` of the limits → ``holding``; ValueError outside the envelope."""
        with self._lock:
            self._slot.start_motion("move", pose, speed_scale, "to the requested pose", self._cycle,
                                    self._rec.latest, self.record_sink, feedforward)

    def start_mode(self, kind: str, build) -> None:
        """A mode of one's own: ``build(context, start_pose)`` returns its controller (ControllerSlot.start_mode)."""
        with self._lock:
            self._slot.start_mode(kind, build, self._cycle, self._rec.latest, self.record_sink)

    def stream_start(self, controller: str = "computed_force", gain: float | None = None,
                     tau: float | None = None, source: str | None = None, feedforward: bool = True) -> None:
        """From ``holding``: follow streamed targets → ``streaming`` (a new session), with a law built
        from this request and the defaults only (``gain`` None: k*, ``tau`` None: τ of (49) at the
        pose held), checked against ``[limits.controller]`` (ValueError naming field, value, limit,
        unit; nothing changes). ``source`` "udp:HOST:PORT": the only sender followed; None: the first."""
        check_name(controller)
        check_parameters(self.cfg, gain, tau)
        source = canonical_source(source) if source is not None else None
        with self._lock:
            self._slot.start_stream(controller, gain, tau, source, self._cycle, self._rec.latest,
                                    self.record_sink, feedforward)

    def stream_accept(self, source: str | None = None) -> str | None:
        """While streaming: follow ``source`` from now on instead of the bound one, or, with None,
        the first sender from now on. Returns the source given up. StateError when not streaming."""
        source = canonical_source(source) if source is not None else None
        with self._lock:
            return self._slot.streaming().accept(source)

    def stream_stop(self) -> None:
        """``streaming`` → ``holding`` where the platform is (a jerk-limited stop), with the
        holding controller's own validated parameters again (computed force, τ of (49) at the pose)."""
        with self._lock:
            self._slot.stop_stream(self._cycle)

    def stream_target(self, pose: np.ndarray, source: str = "", arrived: float | None = None) -> dict:
        """One streamed target (cm, rad) from ``source``, arrived at ``arrived`` (time.monotonic() s; None:
        now): ``{"followed": bool, "reason"}``, a target outside the envelope not followed, counted as
        limited. StateError when not streaming or another source is streaming (StreamController.target)."""
        with self._lock:
            return self._slot.streaming().target(pose, source, self._cycle, arrived)

    def stream_dropped(self, count: int = 1) -> None:
        """Count targets refused before the loop (a garbled datagram, a second source)."""
        with self._lock:
            self._slot.dropped(count)

    def motion_status(self) -> dict | None:
        """The active mode: kind, label, target, seconds left, controller, stream counters, session."""
        return self._slot.motion_status()

    def timing(self) -> dict:
        """Period (median), lateness of cycle starts (jitter p50/p99/max), largest gap, overruns, stalls."""
        return self._timing.summary(self.dt)

    def run_metrics(self, run_id: str) -> dict | None:
        return self._slot.metrics.get(run_id)

    def latest(self) -> CycleRecord | None:
        return self._rec.latest

    def status(self) -> LoopStatus:
        """The loop's plain status for a telemetry frame (shaped at the server's edge)."""
        rec = self._rec.latest
        return self._rec.status(self.run_id, self.timing(), self._pipe.rules.cond_halt.halt,
                                self.motion_status() if rec is not None else None)

    def run_realtime(self, stop: threading.Event, max_cycles: int | None = None,
                     period: float | None = None) -> None:
        """Cycles on absolute deadlines at cfg.control.rate_hz until `stop` (control_core.runtime.scheduler, the
        Stall rule); `period` (s of wall time): a simulator faster than real time (no stall detection)."""
        def guarded() -> None:
            try:
                self.step()
            except Exception as exc:   # halts (latched, valves safe) instead of ending the loop
                with self._lock:
                    self._rec.cycle_failed(exc, self._cycle, self.driver, self._pipe.throttle)

        self._pipe.rules.stall.reset()
        self._ctx.clock = time.monotonic
        try:
            self.scheduler.run(stop, guarded, lambda: getattr(self.driver, "paces_cycle", False), max_cycles, period)
        finally:
            self.driver.safe()

    def step(self) -> CycleRecord:
        """Run one control cycle now and return its record."""
        self._cycle += 1
        c, pipe, run, state, latest = self._data, self._pipe, self._slot.run, self._sm.state, self._rec.latest
        c.cycle, c.state, c.warnings = self._cycle, state, []
        frame = self.driver.read()
        self.scheduler.t_frame = t_frame = time.perf_counter()
        stall = pipe.stall(t_frame, frame, run, state)      # judged before anything of this cycle is written
        xi, fault, hold = pipe.read(frame, c, latest, run)
        if stall is not None:
            fault = stall
        if fault is None and not hold:
            fault = pipe.estimate(frame, xi, state, run is not None)
        f, cond, margins, fault = pipe.statics_stage(c, fault)
        with self._lock:
            return self._control_stage(c, xi, f, cond, margins, fault)

    def _control_stage(self, c: CycleData, xi, f, cond: float, margins, fault: str | None) -> CycleRecord:
        """The halt latch, the pending controller, the active controller's command, the write and
        the record (lock held)."""
        sm, slot, latch = self._sm, self._slot, self._latch
        latch.honour(fault, self._pipe.rules.standstill.take_alarm())
        if slot.pending is not None or sm.state == "halted":
            slot.activate_pending(c.cycle, self._rec.latest, self.record_sink)
        active = slot.active
        if active is not None:
            inp = self._input          # one object reused every cycle (no allocation)
            inp.cycle, inp.xi, inp.f, inp.warnings = c.cycle, xi, f, c.warnings
            cmd = active.update(inp)
        else:
            cmd = _REST
        if cmd.fault is not None:
            latch.latch(cmd.fault)
        if cmd.finished or cmd.successor is not None:
            slot.switch(None if cmd.finished else cmd.successor, c.cycle)
        if sm.state != "halted" and not math.isfinite(float(cmd.u.sum())):
            latch.latch("non-finite valve command (internal error)")
        if sm.state == "halted":
            # Every cycle while latched: valves closed and disabled (the I/O unit's watchdog fed an "off").
            if slot.active is not None and slot.run is None:
                slot.switch(None, c.cycle)
            cmd = Command(cmd.r, cmd.k, np.zeros(6), cmd.pose_cmd, cmd.t)
            self.driver.safe()
        else:
            self.driver.write(cmd.u)
        return self._rec.record(c.cycle, xi, f, cond, margins, cmd, c.warnings)
