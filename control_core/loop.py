"""The real-time control loop (docs/SPEC.md sections 8-10, Fig. 4): read → estimate → monitor → control → write.

One cycle, in the paper's order: read the frame and convert volts → the sensor rules
(control_core.monitors) → the pose (control_core.estimator: gyro integration (37), full FK or a
fusion; position by half-FK (9)-(16)) → static forces and cond(D) (31) and the statics rules →
the state machine's transitions (control_core.states) → reference r_i(t) → gains of the run's
controller (control_core.controllers, eq. (46)) → u_i = k_i (r_i − ξ_i) (45) → saturation →
write. The run's metrics accumulate in control_core.run_metrics; the schedule and its timing are
control_core.scheduler.

Every motion that is not the trajectory itself — park, engage, move, a run's homing, streaming —
is one online jerk-limited generator (control_core.motion) computed each cycle
(control_core.modes).

What stays here: the lock (state changes and the valve write), the halt latch, and a short step.
Faults of the loop itself: a cycle that starts more than ``safety.stall_s`` late (the loop was
stalled) halts an active run and is counted in any other state; an exception inside a cycle
halts once with its cause named (its traceback logged once, repeats summarised at most every
``LOG_REPEAT_S``), the halt cycle is logged with the valves zero, and ``reset()`` asks the
driver to ``recover()`` before it returns to ``idle``.

The loop never touches a device except through :class:`~control_core.drivers.base.Driver`.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from .config import Config
from .controller import tau_from_k_star
from .controllers import CONTROLLERS, Controller, build_controller, check_name, check_parameters
from .drivers.base import Driver, SensorFrame
from .errors import LoadMarginFault, SingularConfiguration
from .estimator import PoseEstimator
from .hydraulics import load_margins
from .geometry import Geometry
from .kinematics import inverse_kinematics
from .modes import (MotionTask, StreamCounters, canonical_source, hold_due, is_finite_pose, pose_from_config,
                    stream_rate)
from .monitors import SENSOR_RULES, STATICS_RULES, CycleData, LostFrames, Stall, Standstill, build_rules
from .motion import Envelope, MotionGenerator, MotionLimits
from .reference import TrajectoryReference
from .records import LOG_COLUMNS, POSE_NAMES, CycleRecord, LoopStatus, RunSpec, Sessions, pose_from_dict, pose_to_dict
from .run_metrics import RunEnd, RunMetrics
from .scheduler import LOG_REPEAT_S, LogThrottle, Scheduler, Timing
from .states import (ACTIVE_STATES, MOTION_STATES, RESTING_STATES, RUN_STATES, RUN_STATUSES, START_STATES, STATES,
                     STREAM_START_STATES, TRACKING_STATES, Event, StateError, StateMachine)
from .statics import Payload, StaticsModel, balanced_payload, static_forces

__all__ = ["ControlLoop", "RunSpec", "CycleRecord", "LoopStatus", "StateError", "STATES", "RUN_STATES",
           "MOTION_STATES", "ACTIVE_STATES", "START_STATES", "STREAM_START_STATES", "TRACKING_STATES",
           "RUN_STATUSES", "CONTROLLERS", "LOG_COLUMNS", "POSE_NAMES",
           "GYRO_AXES", "LOG_REPEAT_S", "pose_to_dict", "pose_from_dict", "default_tau", "default_tau_at"]

log = logging.getLogger(__name__)

GYRO_AXES = "PQR"


def default_tau(cfg: Config, geom: Geometry, trajectory, payload: Payload) -> float:
    """Default τ of the computed-force controller, eq. (49), s (docs/API.md, POST /api/runs).

    k* = cfg.control.k_star and f* the static link force at [0, 0, z_mid, 0, 0, 0] with the
    payload's total weight moved to O_P (the paper's balanced calibration), z_mid the middle of
    the trajectory's z range.
    """
    z = trajectory.poses[:, 2]
    return default_tau_at(cfg, geom, 0.5 * (float(z.min()) + float(z.max())), payload)


def default_tau_at(cfg: Config, geom: Geometry, z_mid: float, payload: Payload) -> float:
    """τ of eq. (49) from k* and f* at [0, 0, z_mid, 0, 0, 0] with the payload's weight at O_P, s."""
    model = StaticsModel.build(cfg, geom, balanced_payload(payload.weight) if payload.weight > 0 else Payload())
    f_star = static_forces(model, np.array([0.0, 0.0, z_mid, 0.0, 0.0, 0.0])).f_p
    return tau_from_k_star(cfg.control.k_star, float(f_star[0]), cfg.actuator)


class _Run:
    """A run under way: its request, controller, phase boundaries (cycles), homing move and metrics."""

    def __init__(self, spec: RunSpec, controller: Controller, reference: TrajectoryReference, start_cycle: int,
                 initial_test_cycles: int, overruns_at_start: int):
        self.spec = spec
        self.controller = controller
        self.reference = reference
        self.start_cycle = start_cycle
        self.initial_test_cycles = initial_test_cycles
        self.homing_cycles = 0
        self.homing_from: np.ndarray | None = None
        self.r_at_rest: np.ndarray | None = None      # r of homing_from, cm
        self.homing: MotionGenerator | None = None
        self.running_start_cycle: int | None = None
        self.metrics = RunMetrics(overruns_at_start)

    def time(self, cycle: int, dt: float) -> float:
        """Trajectory time of `cycle`, s (negative before the running phase)."""
        if self.running_start_cycle is not None:
            return (cycle - self.running_start_cycle) * dt
        return (cycle - self.start_cycle - self.initial_test_cycles - self.homing_cycles) * dt


class ControlLoop:
    """The loop over one driver. Thread-safe entry points: start_run, halt, reset, set_thresholds,
    set_payload, the operating modes, status, timing; everything else runs in the loop's thread.
    """

    def __init__(self, cfg: Config, driver: Driver, payload: Payload | None = None,
                 record_sink: Callable[[CycleRecord], None] | None = None):
        self.cfg = cfg
        self.driver = driver
        self.geom = Geometry.from_config(cfg)
        self.dt = 1.0 / cfg.control.rate_hz
        self.record_sink = record_sink
        #: Called with (run id, status, metrics) when a run ends (its terminal record carries the same).
        self.on_run_end: Callable[[str, str, dict], None] | None = None
        self._payload = payload or Payload()
        self._statics = StaticsModel.build(cfg, self.geom, self._payload)
        self._statics_last: tuple | None = None   # (pose, model, f, cond, margins) of the last statics
        self._envelope = Envelope(cfg, self.geom, self._statics, self.dt, cfg.envelope_cond_limit())
        self._limits = MotionLimits.from_config(cfg)
        self._lock = threading.RLock()     # guards state changes and the write of valves
        self._sm = StateMachine()
        self._halt_reason: str | None = None
        self._halt_request: str | None = None
        self._pending: tuple[RunSpec, Controller, TrajectoryReference] | None = None
        self._run: _Run | None = None
        self._metrics: dict[str, dict] = {}
        self._last_run_id: str | None = None
        self.estimator = PoseEstimator(cfg, self.geom, self.dt)
        self._cycle = 0
        self._frames_lost = 0
        self._recent_warnings: deque = deque(maxlen=32)
        self._latest: CycleRecord | None = None
        self._timing = Timing()
        self.scheduler = Scheduler(self.dt, self._timing)
        self._throttle = LogThrottle()
        self._task: MotionTask | None = None
        self._pending_motion: tuple | None = None
        self._sessions = Sessions()       # the operating mode's session under way (records.py)
        self._data = CycleData()
        self._sensor_rules = build_rules(SENSOR_RULES, cfg, self.dt)
        self._statics_rules = build_rules(STATICS_RULES, cfg, self.dt)
        self._cond_halt_rule, self._cond_rate_rule = self._statics_rules[0], self._statics_rules[1]
        self._standstill = next(r for r in self._sensor_rules if isinstance(r, Standstill))
        self._lost = LostFrames(cfg, self.dt)
        self._stall = Stall(cfg, self.dt)
        self._retracted = cfg.links.retracted_length_cm
        self._v_per_cm = cfg.sensors.lvdt_v_per_cm
        self._u_max = cfg.actuator.u_max_v
        self._warning_horizon = int(round(1.0 / self.dt))

    # ---------------------------------------------------------------- public, thread-safe
    @property
    def state(self) -> str:
        """The console state; "halted" as soon as halt() returned (latched before the next cycle)."""
        return "halted" if self._halt_request is not None else self._sm.state

    @property
    def halt_reason(self) -> str | None:
        return self._halt_request if self._halt_request is not None else self._halt_reason

    @property
    def run_id(self) -> str | None:
        """The current run, else the one starting, else the last one (None before any run)."""
        run = self._run
        if run is not None:
            return run.spec.run_id
        pending = self._pending
        return pending[0].run_id if pending is not None else self._last_run_id

    @property
    def mode(self) -> str:
        return self.driver.mode

    @property
    def payload(self) -> Payload:
        return self._payload

    @property
    def orientation_source(self) -> str:
        return self.estimator.source

    @property
    def gyro(self):
        return self.estimator.gyro

    def thresholds(self) -> dict:
        return {"cond_halt": self._cond_halt_rule.halt, "cond_rate_warn": self._cond_rate_rule.warn}

    @property
    def envelope_cond_limit(self) -> float:
        """The on-line envelope's cond(D) limit in force (under the halt threshold in force)."""
        return self._envelope.cond_limit

    def set_thresholds(self, cond_halt: float | None = None, cond_rate_warn: float | None = None) -> None:
        """Set the on-line halt threshold on cond(D) and the warning rate (1/s); used from the next cycle."""
        for name, v, lo in (("cond_halt", cond_halt, 1.0), ("cond_rate_warn", cond_rate_warn, 0.0)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
                raise ValueError(f"{name} must be a finite number > {lo}, got {v!r}")
        with self._lock:
            if cond_halt is not None:
                self._cond_halt_rule.halt = float(cond_halt)
                # The envelope follows the threshold (a margin below it): a streamed or generated
                # pose above it is not followed, rather than accepted and halted on mid-motion.
                # The motion under way keeps the envelope object and sees the new limit next cycle.
                self._envelope.cond_limit = self.cfg.envelope_cond_limit(cond_halt)
            if cond_rate_warn is not None:
                self._cond_rate_rule.warn = float(cond_rate_warn)

    def set_payload(self, payload: Payload) -> None:
        """The payload in force for the loop's statics; refused while a run is active."""
        with self._lock:
            if self._sm.state in ACTIVE_STATES or self._pending is not None:
                raise StateError(f"cannot change the payload while a run is {self._sm.state}")
            self._statics = StaticsModel.build(self.cfg, self.geom, payload)
            self._envelope = Envelope(self.cfg, self.geom, self._statics, self.dt,
                                      self.cfg.envelope_cond_limit(self._cond_halt_rule.halt))
            self._payload = payload

    def start_run(self, spec: RunSpec) -> None:
        """Accept a run: initial_test → homing → running → done. StateError unless idle/done."""
        controller = build_controller(
            spec.controller, self.cfg, self.dt, gain=spec.gain, tau=spec.tau,
            default_tau=lambda: default_tau(self.cfg, self.geom, spec.trajectory, self._payload))
        # The trajectory's references, computed here rather than in the control cycle.
        reference = TrajectoryReference(spec.trajectory, self.geom, self._retracted, self.dt)
        with self._lock:
            state = self.state
            if state not in START_STATES or self._pending is not None:
                why = f" ({self.halt_reason})" if state == "halted" else ""
                what = "a run is starting" if self._pending is not None else f"the console is {state}{why}"
                raise StateError(f"a run can start only when {', '.join(START_STATES)}; {what}")
            self._pending = (spec, controller, reference)

    def halt(self, reason: str = "operator halt") -> None:
        """Emergency halt: valves to zero at once (driver.safe()), latched; the loop logs the halt cycle next."""
        with self._lock:
            if self._halt_request is None and self._sm.state != "halted":
                self._halt_request = reason
            self._pending = None
            try:
                self.driver.safe()
            except Exception:  # a dead link must not stop the halt from latching
                log.exception("driver.safe() failed during halt")

    def reset(self) -> None:
        """Clear a latched halt → idle. StateError when not halted.

        The driver is asked to ``recover()`` first (the simulator puts a plant whose state is not
        finite back at rest); when it cannot, StateError says why and the halt stays latched.
        The loop's own history (pose estimate, sensor and cond(D) histories) starts afresh: the
        next cycle re-estimates the pose from the LVDTs by full forward kinematics.
        """
        with self._lock:
            if self._sm.state != "halted" and self._halt_request is None:
                raise StateError(f"reset clears a halt; the console is {self._sm.state}")
            if self._halt_request is not None and self._sm.state != "halted":
                raise StateError("the halt is being latched; retry")
            recover = getattr(self.driver, "recover", None)
            if recover is not None:
                try:
                    recover()
                except Exception as exc:
                    raise StateError(f"cannot reset: {exc}") from None
            if self._run is not None:
                self._announce(self._end_run("halted"))
            self._sm.fire(Event.RESET)
            self._halt_reason = None
            self._pending = None
            self._task = None
            self._pending_motion = None
            self._sessions.end(self._latest)
            for rule in (*self._sensor_rules, *self._statics_rules, self._lost):
                rule.reset()
            self.estimator.reset()

    # ---------------------------------------------------------------- operating modes
    def park(self) -> None:
        """Move to the park pose (``motion.park_pose``) → ``parking`` → ``parked`` (valves zero)."""
        self._start_motion("park", pose_from_config(self.cfg.motion.park_pose), 1.0, "to the park pose")

    def engage(self) -> None:
        """Move to the neutral pose (``motion.neutral_pose``) → ``moving`` → ``holding``."""
        self._start_motion("move", pose_from_config(self.cfg.motion.neutral_pose), 1.0, "to the neutral pose",
                           session="engage")

    def move(self, pose: np.ndarray, speed_scale: float = 1.0) -> None:
        """Move to ``pose`` (cm, rad) at ``speed_scale`` of the configured limits → ``holding`` there.
        ValueError (with the limit) when the target is outside the on-line envelope."""
        self._start_motion("move", pose, speed_scale, "to the requested pose")

    def _start_motion(self, kind: str, target: np.ndarray, speed_scale: float, label: str,
                      session: str | None = None) -> None:
        if not is_finite_pose(target):
            raise ValueError(f"the target pose must be 6 finite numbers, got {target!r}")
        if not (isinstance(speed_scale, (int, float)) and math.isfinite(speed_scale) and 0 < speed_scale <= 1):
            raise ValueError(f"speed_scale must be in (0, 1], got {speed_scale!r}")
        target = np.asarray(target, dtype=float)
        margin = -self.cfg.links.length_tolerance_cm if kind == "park" else None
        verdict = self._envelope.check(target, None, margin)[0]
        if not verdict.ok:
            raise ValueError(f"target outside the on-line envelope: {verdict.message}")
        with self._lock:
            state = self.state
            if state not in START_STATES or self._pending is not None:
                why = f" ({self.halt_reason})" if state == "halted" else ""
                raise StateError(f"{'park' if kind == 'park' else 'a move'} can start only when "
                                 f"{', '.join(START_STATES)}; the console is {state}{why}")
            # The mode's own controller, checked against [limits.controller] before anything
            # changes (the task built at the next cycle after a reset uses the same law).
            task = self._task
            start = task.generator.pose if task is not None else self.estimator.pose
            self._motion_controller(self._default_motion_tau(start, target))
            if self.estimator.known:
                self._create_task(kind, target, speed_scale, label)
            else:  # just after a reset: the task starts at the next cycle's pose estimate
                self._task = None
                self._pending_motion = (kind, target, speed_scale, label)
            self._sm.fire(Event.PARK if kind == "park" else Event.MOVE)
            self._sessions.begin(session or kind, self._latest)
            log.info("%s %s", self._sm.state, label)

    def _motion_controller(self, tau: float) -> Controller:
        """The computed-force law of a mode (park, engage, move, hold), checked against
        ``[limits.controller]`` like every controller."""
        return build_controller("computed_force", self.cfg, self.dt, tau=tau)

    def _default_motion_tau(self, start: np.ndarray, target: np.ndarray) -> float:
        """τ of (49) for a motion from ``start`` to ``target``: at their middle z, with the payload in force, s."""
        return default_tau_at(self.cfg, self.geom, 0.5 * (float(start[2]) + float(target[2])), self._payload)

    def _create_task(self, kind: str, target: np.ndarray, speed_scale: float, label: str) -> None:
        """The motion task from where the platform is (the motion under way's reference, else the
        estimated pose) to ``target`` (lock held)."""
        task = self._task
        start = task.generator.pose if task is not None else self.estimator.pose.copy()
        tau = self._default_motion_tau(start, target)
        self._task = MotionTask.create(kind, self.cfg, self.geom, self._envelope, start, target,
                                       self._motion_controller(tau), tau, speed_scale, label)

    def stream_start(self, controller: str = "computed_force", gain: float | None = None,
                     tau: float | None = None, source: str | None = None) -> None:
        """From ``holding``: follow streamed targets (:meth:`stream_target`) → ``streaming``.

        The stream's controller is built from what this request gives and the defaults, never
        from an earlier mode's: ``gain`` None is k*, ``tau`` None is τ of (49) at the pose held.
        Both are checked against ``[limits.controller]`` (the limits of a run, one definition:
        control_core.controllers.check_parameters); ValueError naming field, value, limit and
        unit, and nothing changes. ``source`` (e.g. "udp:127.0.0.1:5000"): the only sender
        followed; None: the first sender after the start is bound."""
        check_name(controller)
        check_parameters(self.cfg, gain, tau)
        source = canonical_source(source) if source is not None else None
        with self._lock:
            task = self._task
            if self.state != "holding" or task is None:
                raise StateError(f"streaming starts from holding; the console is {self.state}")
            new_tau = tau if tau is not None else self._default_motion_tau(task.generator.pose, task.generator.pose)
            law = build_controller(controller, self.cfg, self.dt, gain=gain, tau=new_tau)  # before any change
            task.tau, task.controller = new_tau, law
            task.kind, task.label = "stream", "streaming"
            # A new stream: a new source (the named one, else the first sender) and counts.
            task.stream = StreamCounters(source=source, named=source is not None, last_cycle=self._cycle)
            self._sm.fire(Event.STREAM_START)
            self._sessions.begin("stream", self._latest)
            log.info("streaming (%s, gain %s V/cm, tau %s s)", controller, law.gain, law.tau)

    def stream_accept(self, source: str | None = None) -> str | None:
        """While streaming: follow ``source`` from now on instead of the bound one (a sender that
        restarted on another port), or, with None, the first sender from now on. Returns the
        source given up (None when none was bound). StateError when not streaming."""
        source = canonical_source(source) if source is not None else None
        with self._lock:
            task = self._task
            if self.state != "streaming" or task is None:
                raise StateError(f"not streaming; the console is {self.state}")
            counters = task.stream
            old = counters.source
            counters.source, counters.named = source, source is not None
            log.info("stream source %s → %s", old, source or "the next sender")
            return old

    def stream_stop(self) -> None:
        """``streaming`` → ``holding`` where the platform is (a jerk-limited stop), with the
        holding controller's own validated parameters again (the computed-force gain, τ of (49)
        at the pose): nothing of the stream's controller stays in force."""
        with self._lock:
            if self.state != "streaming" or self._task is None:
                raise StateError(f"no stream to stop; the console is {self.state}")
            task = self._task
            pose = task.generator.pose
            tau = self._default_motion_tau(pose, pose)
            law = self._motion_controller(tau)   # before any change
            task.tau, task.controller = tau, law
            task.kind, task.label = "hold", "holding"
            task.retarget(pose)
            self._sm.fire(Event.STREAM_STOP)

    def stream_target(self, pose: np.ndarray, source: str = "") -> dict:
        """One streamed target (cm, rad) from ``source``. Returns ``{"followed": bool, "reason"}``:
        a target outside the envelope is not followed (the last admissible one is kept) and counted
        as limited. StateError when not streaming or when another source is streaming."""
        with self._lock:
            task = self._task
            if self.state != "streaming" or task is None:
                raise StateError(f"not streaming; the console is {self.state}")
            counters = task.stream
            if counters.source is None:
                counters.source = source
            elif source != counters.source:
                counters.dropped += 1
                raise StateError(f"a stream from {counters.source} is active; {source} refused")
            counters.received += 1
            stream_rate(counters, self._cycle, self.dt)
            if not is_finite_pose(pose):
                counters.dropped += 1
                return {"followed": False, "reason": "target is not 6 finite numbers"}
            verdict = task.admissible(np.asarray(pose, float))
            if not verdict.ok:
                counters.limited += 1
                self._recent_warnings.append((self._cycle, f"stream target not followed: {verdict.message}"))
                return {"followed": False, "reason": verdict.message}
            counters.held = False
            task.retarget(pose)
            return {"followed": True, "reason": None}

    def stream_dropped(self, count: int = 1) -> None:
        """Count targets refused before the loop (a garbled datagram, a second source)."""
        with self._lock:
            if self._task is not None:
                self._task.stream.dropped += count

    def motion_status(self) -> dict | None:
        """The active mode: kind, label, target, seconds left, controller, stream counters."""
        task = self._task
        if task is None:
            return None
        return {"kind": task.kind, "label": task.label, "target": pose_to_dict(task.target),
                "seconds_left": task.seconds_left(), "controller": task.controller.name,
                "gain": task.controller.gain, "tau": task.controller.tau,
                "stream": task.stream.as_dict() if task.kind == "stream" else None, "session": self._sessions.current}

    def timing(self) -> dict:
        """Period (median), lateness of the cycles' starts (jitter p50/p99/max: the real lateness,
        however late), the largest gap between two cycle starts, overruns (more than one period
        late) and stalls (more than ``safety.stall_s`` late), ms and counts."""
        return self._timing.summary(self.dt)

    def run_metrics(self, run_id: str) -> dict | None:
        return self._metrics.get(run_id)

    def latest(self) -> CycleRecord | None:
        return self._latest

    def status(self) -> LoopStatus:
        """The loop's plain status for a telemetry frame (shaped at the server's edge)."""
        rec = self._latest
        timing = self.timing()
        now = rec.cycle if rec else 0
        horizon = self._warning_horizon
        warnings = tuple(sorted({w for c, w in list(self._recent_warnings) if now - c <= horizon}))
        return LoopStatus(record=rec, state=self._sm.state, halt_reason=self._halt_reason, run_id=self.run_id,
                          pose=self.estimator.pose.copy(), warnings=warnings,
                          loop={k: timing[k] for k in ("period_ms", "jitter_ms_p99", "overruns")},
                          payload=self._payload, cond_halt=self._cond_halt_rule.halt,
                          motion=self.motion_status() if rec is not None else None)

    # ---------------------------------------------------------------- scheduling
    def run_realtime(self, stop: threading.Event, max_cycles: int | None = None,
                     period: float | None = None) -> None:
        """Run cycles on absolute deadlines at cfg.control.rate_hz until `stop` is set.

        A cycle that starts more than one period late counts as an overrun; the schedule then
        skips the missed deadlines instead of bursting to catch up (the lateness recorded is the
        real one, against the deadline that was missed). A cycle that starts more than
        ``safety.stall_s`` late is a stall: it halts an active run (and is counted otherwise).
        `period` (s of wall time) overrides the schedule for a simulator run faster than real
        time; the control period of the computation stays 1/rate_hz. Faster than real time there
        is no stall detection: the simulated plant advances only when the loop reads it, so a late
        cycle delays simulated time with it and nothing is left driven meanwhile.
        """
        self._stall.reset()
        try:
            self.scheduler.run(stop, self._guarded_step, lambda: getattr(self.driver, "paces_cycle", False),
                               max_cycles, period)
        finally:
            self.driver.safe()

    def _guarded_step(self) -> None:
        """One cycle; an exception inside it halts (latched, valves safe) instead of ending the loop."""
        try:
            self.step()
        except Exception as exc:
            self._internal_fault(exc)

    def _log_throttled(self, key: object, level: int, msg: str, *args, exc_info: bool = False) -> None:
        repeats = self._throttle.check(key)
        if repeats is None:
            return
        if repeats:
            log.log(level, msg + " (%d more times in the last %.0f s)", *args, repeats, LOG_REPEAT_S)
        else:
            log.log(level, msg, *args, exc_info=exc_info)

    def _internal_fault(self, exc: BaseException) -> None:
        """An exception escaped a cycle: halt once with its cause named, close the valves, log the
        halt cycle (valves zero) and end the run. Repeats (a cycle that keeps failing while halted)
        only close the valves again; the log gets one traceback, then a summary now and then."""
        cause = f"{type(exc).__name__}: {exc}"
        if len(cause) > 300:
            cause = cause[:297] + "..."
        tb = exc.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        where = (tb.tb_frame.f_code.co_filename, tb.tb_lineno) if tb is not None else None
        self._log_throttled(("cycle", type(exc).__name__, where), logging.ERROR,
                            "control cycle failed (%s); halting", cause, exc_info=True)
        with self._lock:
            try:
                self.driver.safe()
            except Exception as safe_exc:
                self._log_throttled(("safe", type(safe_exc).__name__), logging.ERROR,
                                    "driver.safe() failed after a failed cycle: %s", safe_exc)
            if self._sm.state == "halted":
                self._halt_request = None
                return
            reason = self._halt_request or (f"internal error in the control cycle ({cause}); valves "
                                            f"closed; reset to continue")
            log.warning("halt: %s", reason)
            self._latch(reason)
            self._halt_request = None
            self._halt_record(reason)

    def _halt_record(self, reason: str) -> None:
        """The record of a cycle that failed: valves zero; it ends the run under way (lock held)."""
        run = self._run
        xi = self._latest.xi.copy() if self._latest is not None else np.zeros(6)
        zeros = np.zeros(6)
        run_end = self._end_run("halted") if run is not None else None
        rec = CycleRecord(run_id=run.spec.run_id if run is not None else self._last_run_id,
                          cycle=self._cycle, t=run.time(self._cycle, self.dt) if run is not None else 0.0,
                          state="halted", r=zeros, xi=xi, u=zeros, k=zeros, f=zeros,
                          pose=self.estimator.pose.copy(), cond=0.0, margins=np.zeros((6, 2)), pose_cmd=None,
                          halt_reason=reason, run_end=run_end, **self._sessions.of("halted"))
        try:
            self._sessions.hand(self.record_sink, rec, run is not None)
        except Exception:
            log.exception("record sink failed for the halt cycle")
        if run is not None:
            self._announce(run_end)
        self._latest = rec

    def _latch(self, reason: str) -> None:
        """Latch the halt with its reason (lock held): the reason is set before the state."""
        self._halt_reason = reason
        self._sm.halt()

    # ---------------------------------------------------------------- one cycle
    def step(self) -> CycleRecord:
        """Run one control cycle now and return its record."""
        self._cycle += 1
        c = self._data
        c.cycle = self._cycle
        c.state = self._sm.state
        c.warnings = []
        frame = self.driver.read()
        self.scheduler.t_frame = t_frame = time.perf_counter()
        stall = self._stall_check(t_frame, frame)        # judged before anything of this cycle is written
        xi, fault, hold = self._read(frame, c)
        if stall is not None:
            fault = stall
        if fault is None and not hold:
            fault = self._estimate(frame, xi)
        f, cond, margins, fault = self._statics_stage(c, fault)
        with self._lock:
            return self._control_stage(c, xi, f, cond, margins, fault)

    # ---------------------------------------------------------------- read and monitor
    def _read(self, frame: SensorFrame, c: CycleData) -> tuple[np.ndarray, str | None, bool]:
        """ξ (cm) from the LVDT volts, a fault (or None), and whether to hold the last values."""
        if frame.lost:
            self._frames_lost += frame.lost
            if self._run is not None:
                self._run.metrics.frames_lost += frame.lost
        latest = self._latest
        if frame.fault:
            return self._last_xi(), frame.fault, False
        lost = self._lost.check_frame(frame.valid, frame.lost)
        if not frame.valid:
            if lost is None and latest is not None:
                return self._last_xi(), None, True
            return (self._last_xi(), lost, False) if lost else (np.zeros(6), "no sensor frame from the I/O unit", False)
        if lost is not None:
            return self._last_xi(), lost, False
        c.lv = lv = np.asarray(frame.lvdt_v, dtype=float)
        c.gv = gv = np.asarray(frame.gyro_v, dtype=float)
        c.lv_list, c.gv_list = lv.tolist(), gv.tolist()
        rules = self._sensor_rules
        fault = rules[0].check(c)                      # shape and finiteness: nothing to convert otherwise
        if fault is not None:
            return self._last_xi(), fault, False
        xi = lv / self._v_per_cm
        c.xi_list = xi.tolist()
        c.u_last = latest.u if latest is not None else None
        for rule in rules[1:]:
            fault = rule.check(c)
            if fault is not None:
                return xi, fault, False
        return xi, None, False

    def _last_xi(self) -> np.ndarray:
        return self._latest.xi.copy() if self._latest is not None else np.zeros(6)

    def _stall_check(self, t_frame: float, frame: SensorFrame) -> str | None:
        """The stall fault of this cycle, or None (under the real-time schedule only)."""
        sched = self.scheduler
        wall = sched.wall_period
        paced = getattr(self.driver, "paces_cycle", False) if wall is not None else False
        late, detail = self._stall.lateness(t_frame, frame.valid, frame.seq, frame.lost, paced,
                                            wall if wall is not None else self.dt,
                                            sched.take_lateness() if wall is not None and not paced else 0.0)
        if wall is None or not sched.real_time or late is None:
            return None
        run = self._run
        if run is not None:
            run.metrics.note_lateness(late)
        limit = self._stall.limit(wall)
        if late <= limit:
            return None
        self._timing.stalls += 1
        if run is not None:
            run.metrics.stalls += 1
        what = self._stall.describe(late, limit, detail)
        if self._sm.state in ACTIVE_STATES:
            return what
        self._log_throttled("stall", logging.WARNING, "%s; no run active, nothing halted", what)
        return None

    def _estimate(self, frame: SensorFrame, xi: np.ndarray) -> str | None:
        state = self._sm.state
        if state == "initial_test":
            mode = "bias"
        elif state in RESTING_STATES and self._run is None:
            mode = "rest"
        elif state in MOTION_STATES:
            mode = "fk"
        else:
            mode = "run"
        return self.estimator.update(frame, xi + self._retracted, mode)

    def _statics_stage(self, c: CycleData, fault: str | None):
        """Static forces, cond(D) and load margins of the estimated pose, and the statics rules.

        The estimator keeps the same pose object while the pose is held (the initial test, a
        frame held over): its statics are then those of the previous cycle, not recomputed."""
        if fault is not None:
            return np.zeros(6), float("nan"), np.zeros((6, 2)), fault
        pose, model, last = self.estimator.pose, self._statics, self._statics_last
        if last is not None and last[0] is pose and last[1] is model:
            f, cond, margins = last[2], last[3], last[4]
        else:
            try:
                res = static_forces(model, pose)
            except SingularConfiguration as exc:
                return np.zeros(6), exc.cond, np.zeros((6, 2)), f"singular configuration: {exc}"
            f, cond = res.f_p, res.cond
            push, pull = load_margins(f, self.cfg.actuator)
            margins = np.empty((6, 2))
            margins[:, 0] = push
            margins[:, 1] = pull
            f.setflags(write=False)        # shared by the records of the cycles that reuse them
            margins.setflags(write=False)
            self._statics_last = (pose, model, f, cond, margins)
        c.cond, c.margins = cond, margins
        for rule in self._statics_rules:
            fault = rule.check(c)
            if fault is not None:
                break
        return f, cond, margins, fault

    # ---------------------------------------------------------------- control and write
    def _control_stage(self, c: CycleData, xi: np.ndarray, f: np.ndarray, cond: float, margins: np.ndarray,
                       fault: str | None) -> CycleRecord:
        """Transitions, reference, gains and valves, the record (lock held)."""
        # A halt request is honoured before anything is written. `state` and `halt_reason` are
        # read without the lock: the reason is set before the state, and the request cleared only
        # after both, so a reader never sees a gap.
        if self._halt_request is not None:
            fault = self._halt_request
        if fault is not None and self._sm.state != "halted":
            log.warning("halt: %s", fault)
            self._latch(fault)
        self._halt_request = None
        alarm = self._standstill.take_alarm()
        if alarm is not None and self._sm.state == "halted" and "platform moving while" not in (self._halt_reason or ""):
            # Motion while halted: the halt stays latched (its cause first), the reason says it too.
            log.warning("%s", alarm)
            self._halt_reason = f"{self._halt_reason}; then {alarm}" if self._halt_reason else alarm
        self._advance_state()
        warnings = c.warnings
        r, k, u, pose_cmd, t = self._control(xi, f, warnings)
        sm = self._sm
        if sm.state != "halted" and not math.isfinite(float(u.sum())):
            self._latch("non-finite valve command (internal error)")
        if sm.state == "halted":
            # Every cycle while latched: the valves closed and (hardware) disabled, which also
            # keeps the I/O unit's watchdog fed with an explicit "off".
            u = np.zeros(6)
            self.driver.safe()
        else:
            self.driver.write(u)
        return self._record(c.cycle, xi, f, cond, margins, r, k, u, pose_cmd, t, warnings)

    def _record(self, cycle, xi, f, cond, margins, r, k, u, pose_cmd, t, warnings) -> CycleRecord:
        """The cycle's record, the run's metrics and, on its last cycle, the run's end (lock held)."""
        run = self._run
        state = self._sm.state
        pose = self.estimator.pose.copy()
        cond = cond if math.isfinite(cond) else 0.0
        for w in warnings:
            self._recent_warnings.append((cycle, w))
        run_end = None
        if run is not None:
            if state == "running" and pose_cmd is not None:
                run.metrics.add_running(pose, pose_cmd, r, xi, cond, len(warnings))
            if state in ("done", "halted"):
                run_end = self._end_run(state)
        # A record names its run; between runs, the last one (so a frame never pairs a new
        # run's id with the previous run's state).
        rec = CycleRecord(run_id=run.spec.run_id if run is not None else self._last_run_id, cycle=cycle, t=t,
                          state=state, r=r, xi=xi, u=u, k=k, f=f, pose=pose, cond=cond, margins=margins,
                          pose_cmd=pose_cmd, warnings=tuple(warnings), halt_reason=self._halt_reason,
                          run_end=run_end, **self._sessions.of(state))
        self._sessions.hand(self.record_sink, rec, run is not None)
        self._latest = rec
        if run_end is not None:
            self._announce(run_end)
        return rec

    def _advance_state(self) -> None:
        """State transitions at the start of the control part of a cycle (lock held)."""
        sm = self._sm
        if sm.state == "halted":
            self._task = None
            self._pending_motion = None
            return
        if self._pending is not None and sm.state in START_STATES:
            self._begin_run(*self._pending)
        if self._pending_motion is not None and sm.state in MOTION_STATES and self.estimator.known:
            self._create_task(*self._pending_motion)
            self._pending_motion = None
        if self._task is not None and sm.state == "streaming":
            self._stream_watchdog(self._task)
        run = self._run
        if run is None:
            return
        elapsed = self._cycle - run.start_cycle
        if sm.state == "initial_test" and elapsed >= run.initial_test_cycles:
            bias = self.estimator.finish_bias()
            log.info("run %s: gyro bias %s V; homing (%d cycles)", run.spec.run_id, np.round(bias, 5), run.homing_cycles)
            # Re-plan from the pose at rest now (the estimate did not move; the plan made at the
            # start of the run gave the trajectory time of the initial test).
            self._plan_homing(run)
            sm.fire(Event.BIAS_DONE)
        if sm.state == "homing" and elapsed >= run.initial_test_cycles + run.homing_cycles:
            sm.fire(Event.HOMED)
            run.running_start_cycle = self._cycle
        if sm.state == "running" and run.time(self._cycle, self.dt) > run.spec.trajectory.duration + 1e-9:
            sm.fire(Event.TRAJECTORY_END)

    def _begin_run(self, spec: RunSpec, controller: Controller, reference: TrajectoryReference) -> None:
        self._sessions.end(self._latest)
        self._pending = None
        self._task = None
        self._pending_motion = None
        n_init = int(round(self.cfg.control.initial_test_s / self.dt))
        self._run = _Run(spec, controller, reference, self._cycle, n_init, self._timing.overruns)
        self._last_run_id = spec.run_id
        self.estimator.start_bias()
        self._plan_homing(self._run)
        self._sm.fire(Event.START_RUN)
        log.info("run %s: initial test (%d cycles)", spec.run_id, n_init)

    def _stream_watchdog(self, task: MotionTask) -> None:
        """Stream loss: no target for stream_timeout_ms → hold in place; for stream_park_s → park."""
        m, counters = self.cfg.motion, task.stream
        if hold_due(counters, self._cycle, self.dt, m.stream_park_s):
            log.warning("stream lost for %.1f s: parking", m.stream_park_s)
            self._recent_warnings.append((self._cycle, f"stream lost for {m.stream_park_s:g} s: parking"))
            park = pose_from_config(m.park_pose)
            # A mode change: the park's own controller (τ of (49)), not the stream's.
            tau = self._default_motion_tau(task.generator.pose, park)
            self._task = MotionTask.create("park", self.cfg, self.geom, self._envelope, task.generator.pose, park,
                                           self._motion_controller(tau), tau, 1.0,
                                           "to the park pose (stream lost)")
            self._sm.fire(Event.STREAM_LOST)
        elif not counters.held and hold_due(counters, self._cycle, self.dt, m.stream_timeout_ms / 1000):
            counters.held = True
            task.retarget(task.generator.pose)
            self._recent_warnings.append((self._cycle, f"stream: no target for {m.stream_timeout_ms:g} ms; holding"))

    def _plan_homing(self, run: _Run) -> None:
        """The homing move: the online generator from the pose at rest to the trajectory's first
        pose, within the motion limits, lasting at least ``homing_min_s``."""
        start = self.estimator.pose.copy()
        target = np.asarray(run.spec.trajectory.pose_at(0.0), dtype=float)
        gen = MotionGenerator(self._limits.scaled(self.cfg.motion.homing_speed_scale), self.dt)
        gen.reset(start)
        gen.set_target(target)
        duration = max(self.cfg.control.homing_min_s, gen.planned_duration())
        run.homing_from, run.homing = start, gen
        run.r_at_rest = inverse_kinematics(self.geom, start) - self._retracted
        run.r_at_rest.setflags(write=False)   # shared by the records of the cycles at rest
        run.homing_cycles = int(math.ceil(duration / self.dt - 1e-9))

    def _control(self, xi: np.ndarray, f: np.ndarray, warnings: list[str]):
        """Reference, gains and valve voltages for the current state (lock held)."""
        run = self._run
        state = self._sm.state
        if self._task is not None and state in MOTION_STATES:
            return self._control_motion(self._task, xi, f, warnings)
        if run is None or state not in ("initial_test", "homing", "running", "done", "halted"):
            return np.zeros(6), np.zeros(6), np.zeros(6), None, 0.0
        t = run.time(self._cycle, self.dt)
        if state in ("running", "done"):
            pose_cmd, r = run.reference.at(self._cycle - run.running_start_cycle)
        elif state == "homing":
            pose_cmd = run.homing.step().pose
            r = inverse_kinematics(self.geom, pose_cmd) - self._retracted
        else:   # at rest before homing (the initial test), or the cycle that halted the run
            pose_cmd, r = run.homing_from, run.r_at_rest
        if state not in ("homing", "running"):
            return r, np.zeros(6), np.zeros(6), pose_cmd, t
        k, u, saturated = self._valves(run.controller, r - xi, f, warnings)
        if k is None:
            return r, np.zeros(6), np.zeros(6), pose_cmd, t
        run.metrics.saturated_cycles += saturated
        return r, k, u, pose_cmd, t

    def _valves(self, controller: Controller, e: np.ndarray, f: np.ndarray, warnings: list[str]):
        """Gains k (V/cm), valve voltages u = k·e (V) saturated at ±u_max, and whether it saturated;
        (None, None, False) after a load-margin fault (the loop is then halted with its reason)."""
        try:
            k = controller.gains(f, e)
        except LoadMarginFault as exc:
            self._latch(f"load margin fault: {exc}")
            return None, None, False
        u = k * e
        u_max = self._u_max
        ul = u.tolist()
        if max(ul) > u_max or min(ul) < -u_max:
            # The amplifier's input range is a physical limit: the command is saturated there,
            # and the operator is told (a warning each cycle it happens).
            sat = np.abs(u) > u_max
            u = np.clip(u, -u_max, u_max)
            warnings.append("valve saturated on link(s) " + ",".join(str(i + 1) for i in np.flatnonzero(sat)))
            return k, u, True
        return k, u, False

    def _control_motion(self, task: MotionTask, xi: np.ndarray, f: np.ndarray, warnings: list[str]):
        """Park, move, hold or stream: one generator step through the envelope, then the valves."""
        pose_cmd = task.reference(warnings)
        r = inverse_kinematics(self.geom, pose_cmd) - self._retracted
        k, u, _ = self._valves(task.controller, r - xi, f, warnings)
        if k is None:
            self._task = None
            return r, np.zeros(6), np.zeros(6), pose_cmd, 0.0
        if task.kind in ("park", "move") and task.settled(r, xi, self.cfg.motion.settle_tolerance_cm):
            if task.kind == "park":
                self._task = None
                self._sm.fire(Event.PARK_SETTLED)
                log.info("parked")
                return r, np.zeros(6), np.zeros(6), pose_cmd, 0.0
            task.kind, task.label = "hold", "holding"
            self._sm.fire(Event.MOVE_SETTLED)
            log.info("holding")
        return r, k, u, pose_cmd, 0.0

    # ---------------------------------------------------------------- a run's end
    def _end_run(self, status: str) -> RunEnd:
        """Close the run under way: its metrics, stored and returned as the run's end (lock held)."""
        run = self._run
        self._run = None
        cycles = self._cycle - run.start_cycle + 1
        timing = self._timing.recent(cycles)
        acc = run.metrics
        timing["period_ms"] = self.timing()["period_ms"]
        timing["overruns"] = self._timing.overruns - acc.overruns_at_start
        timing["stalls"] = acc.stalls
        timing["jitter_ms_max"] = max(timing["jitter_ms_max"], acc.late_max * 1e3)
        params = run.controller.params()
        reason = self._halt_reason if status == "halted" else None
        metrics = acc.result(status, reason, params, self.estimator.source, cycles, timing)
        self._metrics[run.spec.run_id] = metrics
        log.info("run %s %s: spread %.4f cm", run.spec.run_id, status, acc.spread_max)
        return RunEnd(run.spec.run_id, status, metrics, reason)

    def _announce(self, end: RunEnd) -> None:
        if self.on_run_end is not None:
            try:
                self.on_run_end(end.run_id, end.status, end.metrics)
            except Exception:
                log.exception("on_run_end callback failed")
