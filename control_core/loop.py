"""The real-time control loop and the console's state machine (SPEC.md sections 8-10, Fig. 4).

One cycle, in the paper's order: read → convert volts → orientation (gyro integration (37),
bias removed; or full FK; or a fusion) → position (half-FK (9)-(16)) → static forces and cond(D)
(31) → reference r_i(t) → gains (46) → u_i = k_i (r_i − ξ_i) (45) → saturation → write.

States (one explicit machine; valves are non-zero only in ``homing`` and ``running``):

- ``idle``: no run; sensors read and the pose estimated, valves zero.
- ``initial_test``: a run has been accepted; the platform is held at rest (valves zero) while
  the gyro bias is averaged ("initial testing" of the paper).
- ``homing``: a smooth move (cosine profile in pose space) from the pose at rest to the
  trajectory's first pose, under the run's controller.
- ``running``: the trajectory is tracked; trajectory time t starts at 0.
- ``done``: the trajectory ended; valves zero; a new run may start.
- ``halted``: latched after an emergency halt or an on-line safety fault, with the reason;
  valves zero until ``reset()`` (→ ``idle``).
- ``parking`` → ``parked``: a jerk-limited move to the park pose (config, default fully
  retracted), then valves zero there.
- ``moving`` → ``holding``: a jerk-limited move (engage: to the neutral pose; move: to a given
  pose), then closed-loop at the target with the valves driven.
- ``streaming``: following streamed targets through the generator and the on-line envelope
  (control_core/modes.py); no target for a while → hold in place, for longer → park.

Every motion that is not the trajectory itself — park, engage, move, a run's homing, streaming —
is one online jerk-limited generator (control_core/motion.py) computed each cycle.

Faults of the loop itself: a cycle that starts more than ``safety.stall_periods`` control
periods late (the loop was stalled) halts an active run with a stall reason and is counted in
any other state; an exception inside a cycle halts once with its cause named (its traceback
logged once, repeats summarised at most every ``LOG_REPEAT_S``), the halt cycle is logged with
the valves zero, and ``reset()`` asks the driver to ``recover()`` (the simulator puts a plant
whose state is no longer finite back at rest) before it returns to ``idle``.

The loop never touches a device except through :class:`~control_core.drivers.base.Driver`.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .config import Config
from .controller import computed_force_gain, tau_from_k_star
from .drivers.base import Driver, SensorFrame
from .errors import ControlCoreError, ForwardKinematicsError, LoadMarginFault, SingularConfiguration, WorkspaceError
from .hydraulics import load_margins
from .kinematics import Geometry, HalfForwardKinematics, forward_kinematics, inverse_kinematics, rotation_matrix
from .modes import MotionTask, StreamCounters, hold_due, is_finite_pose, pose_from_config, stream_rate
from .motion import Envelope, MotionGenerator, MotionLimits
from .orientation import GyroOrientation
from .statics import Payload, StaticsModel, balanced_payload, static_forces

log = logging.getLogger(__name__)

STATES = ("idle", "initial_test", "homing", "running", "done", "halted",
          "parking", "parked", "moving", "holding", "streaming")
RUN_STATES = ("initial_test", "homing", "running")
MOTION_STATES = ("parking", "moving", "holding", "streaming")
#: States in which the platform is under way (a run or a motion): no payload change.
ACTIVE_STATES = RUN_STATES + MOTION_STATES
#: States from which a run, park, engage or move may start.
START_STATES = ("idle", "done", "parked", "holding")
CONTROLLERS = ("constant", "computed_force")

LOG_COLUMNS: tuple[str, ...] = (
    ("t", "state")
    + tuple(f"r{i}" for i in range(1, 7))
    + tuple(f"xi{i}" for i in range(1, 7))
    + tuple(f"u{i}" for i in range(1, 7))
    + tuple(f"k{i}" for i in range(1, 7))
    + tuple(f"f{i}" for i in range(1, 7))
    + ("x", "y", "z", "alpha", "beta", "gamma", "cond")
)

POSE_NAMES = ("x", "y", "z", "alpha", "beta", "gamma")
GYRO_AXES = "PQR"
#: Repeats of one failure are logged at most once per this many seconds (with their count).
LOG_REPEAT_S = 10.0


class _LogThrottle:
    """The first occurrence of each kind of trouble is logged; repeats are counted and summarised
    at most once every `interval_s` seconds, so an error that recurs every cycle cannot flood the log."""

    def __init__(self, interval_s: float = LOG_REPEAT_S):
        self.interval_s = interval_s
        self._seen: dict[object, list] = {}   # key -> [time of the last line, repeats since]

    def check(self, key: object) -> int | None:
        """None: stay quiet; 0: first occurrence (log it in full); n > 0: log a summary of n repeats."""
        now = time.monotonic()
        entry = self._seen.get(key)
        if entry is None:
            if len(self._seen) > 256:
                self._seen.clear()
            self._seen[key] = [now, 0]
            return 0
        entry[1] += 1
        if now - entry[0] < self.interval_s:
            return None
        repeats, entry[0], entry[1] = entry[1], now, 0
        return repeats


class StateError(RuntimeError):
    """An action not allowed in the console's current state (HTTP 409 at the edge)."""


def pose_to_dict(q: np.ndarray | None) -> dict | None:
    """Core pose (cm, rad) → API Pose dict (cm, degrees)."""
    if q is None:
        return None
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]),
            "alpha": math.degrees(q[3]), "beta": math.degrees(q[4]), "gamma": math.degrees(q[5])}


def pose_from_dict(pose: dict) -> np.ndarray:
    """API Pose dict (cm, degrees) → core pose (cm, rad): the inverse of :func:`pose_to_dict`."""
    return pose_from_config([pose[k] for k in POSE_NAMES])


def default_tau(cfg: Config, geom: Geometry, trajectory, payload: Payload) -> float:
    """Default τ of the computed-force controller, eq. (49), s (API.md, POST /api/runs).

    k* = cfg.control.k_star and f* the static link force at [0, 0, z_mid, 0, 0, 0] with the
    payload's total weight moved to O_P (the paper's balanced calibration), z_mid the middle of
    the trajectory's z range. Gives 0.1628 s for Experiment 1 (paper: 0.1629) and 0.1621 s for
    Experiment 2.
    """
    z = trajectory.poses[:, 2]
    return default_tau_at(cfg, geom, 0.5 * (float(z.min()) + float(z.max())), payload)


def default_tau_at(cfg: Config, geom: Geometry, z_mid: float, payload: Payload) -> float:
    """τ of eq. (49) from k* and f* at [0, 0, z_mid, 0, 0, 0] with the payload's weight at O_P, s."""
    model = StaticsModel.build(cfg, geom, balanced_payload(payload.weight) if payload.weight > 0 else Payload())
    f_star = static_forces(model, np.array([0.0, 0.0, z_mid, 0.0, 0.0, 0.0])).f_p
    return tau_from_k_star(cfg.control.k_star, float(f_star[0]), cfg.actuator)


@dataclass(frozen=True)
class RunSpec:
    """A run request: trajectory, controller and its parameter.

    controller : "constant" (u = gain·e, gain in V/cm) or "computed_force" (eq. (46) with τ in s;
    None → :func:`default_tau`).
    """

    run_id: str
    trajectory: object
    controller: str = "computed_force"
    gain: float = 1.8
    tau: float | None = None


@dataclass(frozen=True)
class CycleRecord:
    """One control cycle, as logged (API.md log.csv) and shown live.

    t : trajectory time, s (negative before the running phase). r, xi : cm, shape (6,).
    u : V. k : V/cm. f : static f_P_ix, kgf. pose : estimated on-line, cm/rad. cond : cond(D).
    """

    run_id: str | None
    cycle: int
    t: float
    state: str
    r: np.ndarray
    xi: np.ndarray
    u: np.ndarray
    k: np.ndarray
    f: np.ndarray
    pose: np.ndarray
    cond: float
    margins: np.ndarray
    pose_cmd: np.ndarray | None
    warnings: tuple[str, ...] = ()
    halt_reason: str | None = None

    @property
    def row(self) -> tuple:
        """The log.csv row in LOG_COLUMNS order (pose angles in degrees)."""
        p = self.pose
        return ((round(self.t, 6), self.state) + tuple(self.r.tolist()) + tuple(self.xi.tolist())
                + tuple(self.u.tolist()) + tuple(self.k.tolist()) + tuple(self.f.tolist())
                + (float(p[0]), float(p[1]), float(p[2]), math.degrees(p[3]), math.degrees(p[4]),
                   math.degrees(p[5]), self.cond))


class _Timing:
    """Period, jitter (start time minus deadline) and overruns of the real-time schedule."""

    def __init__(self, window: int = 6000):
        self.periods = deque(maxlen=window)
        self.jitters = deque(maxlen=window)
        self.overruns = 0
        self.stalls = 0
        self.cycles = 0
        self.last_start: float | None = None
        self._cached: tuple[int, int, dict] | None = None

    def note(self, start: float, deadline: float) -> None:
        if self.last_start is not None:
            self.periods.append(start - self.last_start)
        self.last_start = start
        self.jitters.append(max(0.0, start - deadline))
        self.cycles += 1

    def summary(self, period: float, max_age_cycles: int = 25) -> dict:
        """Timing over the window; recomputed at most every `max_age_cycles` cycles (the
        percentiles over 6000 samples cost ~0.1 ms, too much to redo for every telemetry frame)."""
        cached = self._cached
        if (cached is not None and self.cycles - cached[0] < max_age_cycles
                and cached[1] == (self.overruns, self.stalls)):
            return dict(cached[2])
        out = self._compute(period)
        self._cached = (self.cycles, (self.overruns, self.stalls), out)
        return dict(out)

    def _compute(self, period: float) -> dict:
        j = np.fromiter(self.jitters, float) * 1e3 if self.jitters else np.zeros(1)
        periods = np.fromiter(self.periods, float) if self.periods else np.full(1, period)
        return {"period_ms": float(np.median(periods)) * 1e3, "jitter_ms_p50": float(np.percentile(j, 50)),
                "jitter_ms_p99": float(np.percentile(j, 99)), "jitter_ms_max": float(j.max()),
                "gap_ms_max": float(periods.max()) * 1e3, "overruns": self.overruns, "stalls": self.stalls,
                "cycles": self.cycles}

    def recent(self, n: int) -> dict:
        """Jitter p50/p99/max (ms) over the last `n` cycles (at most the window)."""
        n = max(1, min(int(n), len(self.jitters)))
        if not self.jitters:
            return {"jitter_ms_p50": 0.0, "jitter_ms_p99": 0.0, "jitter_ms_max": 0.0}
        j = np.fromiter(self.jitters, float)[-n:] * 1e3
        return {"jitter_ms_p50": float(np.percentile(j, 50)), "jitter_ms_p99": float(np.percentile(j, 99)),
                "jitter_ms_max": float(j.max())}


@dataclass
class _Run:
    spec: RunSpec
    tau: float | None
    start_cycle: int
    initial_test_cycles: int
    homing_cycles: int = 0
    homing_from: np.ndarray | None = None
    homing_to: np.ndarray | None = None
    homing: MotionGenerator | None = None
    running_start_cycle: int | None = None
    # metrics accumulators (running phase)
    spread_max: float = 0.0
    max_abs_pose_error: np.ndarray = field(default_factory=lambda: np.zeros(6))
    max_link_error: float = 0.0
    cond_max: float = 0.0
    saturated_cycles: int = 0
    warnings: int = 0
    cycles_running: int = 0
    # loop health over this run only
    frames_lost: int = 0
    stalls: int = 0
    overruns_at_start: int = 0
    late_max: float = 0.0


class ControlLoop:
    """The 100 Hz loop over one driver. Thread-safe entry points: start_run, halt, reset,
    set_thresholds, set_payload, snapshot, timing; everything else runs in the loop's thread.
    """

    def __init__(self, cfg: Config, driver: Driver, payload: Payload | None = None,
                 record_sink: Callable[[CycleRecord], None] | None = None):
        self.cfg = cfg
        self.driver = driver
        self.geom = Geometry.from_config(cfg)
        self.half_fk = HalfForwardKinematics(self.geom)
        self.dt = 1.0 / cfg.control.rate_hz
        self.record_sink = record_sink
        self._payload = payload or Payload()
        self._statics = StaticsModel.build(cfg, self.geom, self._payload)
        self._cond_halt = cfg.safety.cond_halt
        self._cond_rate_warn = cfg.safety.cond_rate_warn
        self._lock = threading.RLock()     # guards state changes and the write of valves
        self._state = "idle"
        self._halt_reason: str | None = None
        self._halt_request: str | None = None
        self._pending: RunSpec | None = None
        self._pending_tau: float | None = None
        self._run: _Run | None = None
        self._metrics: dict[str, dict] = {}
        self._last_run_id: str | None = None
        self.gyro = GyroOrientation(cfg.sensors)
        self.orientation_source = cfg.control.orientation_source
        self._pose = np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])
        self._pose_known = False
        self._cycle = 0
        self._lost_in_row = 0
        self._frames_lost = 0
        self._cond_hist: deque = deque(maxlen=max(2, int(round(0.1 / self.dt)) + 1))
        self._stuck = np.zeros(6, dtype=int)
        self._last_lvdt: np.ndarray | None = None
        self._last_lvdt_cycle = 0
        self._last_gyro: np.ndarray | None = None
        self._last_gyro_cycle = 0
        self._recent_warnings: deque = deque(maxlen=32)
        self._latest: CycleRecord | None = None
        self._timing = _Timing()
        self._t_frame = 0.0
        self._prev_t_frame: float | None = None
        self._prev_seq: int | None = None
        # Real-time schedule, set by run_realtime: the wall period, the lateness of the cycle
        # about to run (s) and the lateness above which a cycle is a stall (s).
        self._wall_period: float | None = None
        self._late_s = 0.0
        self._stall_after_s: float | None = None
        self._throttle = _LogThrottle()
        act = cfg.actuator
        # The fastest link speed any valve opening gives at any load the links can carry
        # (eqs. (43)/(44) with p_s a_1 + f and p_s a_2 - f both positive), cm/s.
        self._v_link_max = act.c_w * math.sqrt(act.push_capacity + act.pull_capacity) / act.area_factor * act.u_max_v
        self._gyro_dps_per_v = cfg.sensors.gyro_full_scale_dps / cfg.sensors.gyro_full_scale_v
        self.on_run_end: Callable[[str, str, dict], None] | None = None
        self._task: MotionTask | None = None
        self._pending_motion: tuple | None = None
        self._envelope = Envelope(cfg, self.geom, self._statics, self.dt)
        self._limits = MotionLimits.from_config(cfg)

    # ---------------------------------------------------------------- public, thread-safe
    @property
    def state(self) -> str:
        """The console state; "halted" as soon as halt() returned (latched before the next cycle)."""
        return "halted" if self._halt_request is not None else self._state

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
        return pending.run_id if pending is not None else self._last_run_id

    @property
    def mode(self) -> str:
        return self.driver.mode

    @property
    def payload(self) -> Payload:
        return self._payload

    def thresholds(self) -> dict:
        return {"cond_halt": self._cond_halt, "cond_rate_warn": self._cond_rate_warn}

    def set_thresholds(self, cond_halt: float | None = None, cond_rate_warn: float | None = None) -> None:
        """Set the on-line halt threshold on cond(D) and the warning rate (1/s); used from the next cycle."""
        for name, v, lo in (("cond_halt", cond_halt, 1.0), ("cond_rate_warn", cond_rate_warn, 0.0)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
                raise ValueError(f"{name} must be a finite number > {lo}, got {v!r}")
        with self._lock:
            if cond_halt is not None:
                self._cond_halt = float(cond_halt)
            if cond_rate_warn is not None:
                self._cond_rate_warn = float(cond_rate_warn)

    def set_payload(self, payload: Payload) -> None:
        """The payload in force for the loop's statics; refused while a run is active."""
        with self._lock:
            if self._state in ACTIVE_STATES or self._pending is not None:
                raise StateError(f"cannot change the payload while a run is {self._state}")
            self._statics = StaticsModel.build(self.cfg, self.geom, payload)
            self._envelope = Envelope(self.cfg, self.geom, self._statics, self.dt)
            self._payload = payload

    def start_run(self, spec: RunSpec) -> None:
        """Accept a run: initial_test → homing → running → done. StateError unless idle/done."""
        if spec.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {spec.controller!r}")
        if spec.controller == "constant":
            if not (isinstance(spec.gain, (int, float)) and math.isfinite(spec.gain) and spec.gain > 0):
                raise ValueError(f"gain must be a finite number > 0 V/cm, got {spec.gain!r}")
            tau = None
        else:
            tau = spec.tau if spec.tau is not None else default_tau(self.cfg, self.geom, spec.trajectory, self._payload)
            if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau > 0):
                raise ValueError(f"tau must be a finite number > 0 s, got {tau!r}")
            if tau < 2 * self.dt:
                raise ValueError(f"tau = {tau} s is below two control periods ({2 * self.dt} s): the loop cannot realise it")
        with self._lock:
            state = self.state
            if state not in START_STATES or self._pending is not None:
                why = f" ({self.halt_reason})" if state == "halted" else ""
                what = "a run is starting" if self._pending is not None else f"the console is {state}{why}"
                raise StateError(f"a run can start only when {', '.join(START_STATES)}; {what}")
            self._pending = spec
            self._pending_tau = tau

    def halt(self, reason: str = "operator halt") -> None:
        """Emergency halt: valves to zero at once (driver.safe()), latched; the loop logs the halt cycle next."""
        with self._lock:
            if self._halt_request is None and self._state != "halted":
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
            if self._state != "halted" and self._halt_request is None:
                raise StateError(f"reset clears a halt; the console is {self._state}")
            if self._halt_request is not None and self._state != "halted":
                raise StateError("the halt is being latched; retry")
            recover = getattr(self.driver, "recover", None)
            if recover is not None:
                try:
                    recover()
                except Exception as exc:
                    raise StateError(f"cannot reset: {exc}") from None
            if self._run is not None:
                self._finish_run("halted")
            self._state = "idle"
            self._halt_reason = None
            self._pending = None
            self._task = None
            self._pending_motion = None
            self._lost_in_row = 0
            self._stuck[:] = 0
            self._last_lvdt = None
            self._last_gyro = None
            self._cond_hist.clear()
            self._pose_known = False
            if not np.all(np.isfinite(self._pose)):
                self._pose = np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])

    # ---------------------------------------------------------------- operating modes
    def park(self) -> None:
        """Move to the park pose (``motion.park_pose``) → ``parking`` → ``parked`` (valves zero)."""
        self._start_motion("park", pose_from_config(self.cfg.motion.park_pose), 1.0, "to the park pose")

    def engage(self) -> None:
        """Move to the neutral pose (``motion.neutral_pose``) → ``moving`` → ``holding``."""
        self._start_motion("move", pose_from_config(self.cfg.motion.neutral_pose), 1.0, "to the neutral pose")

    def move(self, pose: np.ndarray, speed_scale: float = 1.0) -> None:
        """Move to ``pose`` (cm, rad) at ``speed_scale`` of the configured limits → ``holding`` there.
        ValueError (with the limit) when the target is outside the on-line envelope."""
        self._start_motion("move", pose, speed_scale, "to the requested pose")

    def _start_motion(self, kind: str, target: np.ndarray, speed_scale: float, label: str) -> None:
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
            if self._pose_known:
                self._create_task(kind, target, speed_scale, label)
            else:  # just after a reset: the task starts at the next cycle's pose estimate
                self._task = None
                self._pending_motion = (kind, target, speed_scale, label)
            self._state = "parking" if kind == "park" else "moving"
            log.info("%s %s", self._state, label)

    def _create_task(self, kind: str, target: np.ndarray, speed_scale: float, label: str) -> None:
        """The motion task from where the platform is (the motion under way's reference, else the
        estimated pose) to ``target`` (lock held)."""
        task = self._task
        start = task.generator.pose if task is not None else self._pose.copy()
        tau = default_tau_at(self.cfg, self.geom, 0.5 * (float(start[2]) + float(target[2])), self._payload)
        self._task = MotionTask.create(kind, self.cfg, self.geom, self._envelope, start, target,
                                       "computed_force", self.cfg.control.k_star, tau, speed_scale, label)

    def stream_start(self, controller: str = "computed_force", gain: float | None = None,
                     tau: float | None = None) -> None:
        """From ``holding``: follow streamed targets (:meth:`stream_target`) → ``streaming``."""
        gain, tau = self._controller_parameters(controller, gain, tau)
        with self._lock:
            if self.state != "holding" or self._task is None:
                raise StateError(f"streaming starts from holding; the console is {self.state}")
            task = self._task
            task.kind, task.controller, task.gain, task.label = "stream", controller, gain, "streaming"
            task.tau = tau if tau is not None else task.tau
            task.stream = StreamCounters(last_cycle=self._cycle)  # a new stream: a new source and counts
            self._state = "streaming"
            log.info("streaming (%s)", controller)

    def stream_stop(self) -> None:
        """``streaming`` → ``holding`` where the platform is (a jerk-limited stop)."""
        with self._lock:
            if self.state != "streaming" or self._task is None:
                raise StateError(f"no stream to stop; the console is {self.state}")
            task = self._task
            task.kind, task.label = "hold", "holding"
            task.retarget(task.generator.pose)
            self._state = "holding"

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
        """The active mode for telemetry: kind, target, seconds left, stream counters."""
        task = self._task
        if task is None:
            return None
        return {"kind": task.kind, "label": task.label, "target": pose_to_dict(task.target),
                "seconds_left": task.seconds_left(), "controller": task.controller,
                "stream": task.stream.as_dict() if task.kind == "stream" else None}

    def _controller_parameters(self, controller: str, gain: float | None, tau: float | None):
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        gain = self.cfg.control.k_star if gain is None else gain
        if not (isinstance(gain, (int, float)) and math.isfinite(gain) and gain > 0):
            raise ValueError(f"gain must be a finite number > 0 V/cm, got {gain!r}")
        if tau is not None and not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau >= 2 * self.dt):
            raise ValueError(f"tau must be a finite number >= two control periods ({2 * self.dt} s), got {tau!r}")
        return float(gain), tau

    def timing(self) -> dict:
        """Period (median), lateness of the cycles' starts (jitter p50/p99/max: the real lateness,
        however late), the largest gap between two cycle starts, overruns (more than one period
        late) and stalls (more than ``safety.stall_periods`` late), ms and counts."""
        return self._timing.summary(self.dt)

    def run_metrics(self, run_id: str) -> dict | None:
        return self._metrics.get(run_id)

    def latest(self) -> CycleRecord | None:
        return self._latest

    def snapshot(self) -> dict:
        """The latest telemetry frame (API.md websocket shape plus run_id, halt_reason, margins,
        pose_cmd, payload, cond_halt)."""
        rec = self._latest
        timing = self.timing()
        loop = {"period_ms": timing["period_ms"], "jitter_ms_p99": timing["jitter_ms_p99"],
                "overruns": timing["overruns"]}
        now = rec.cycle if rec else 0
        horizon = int(round(1.0 / self.dt))
        warnings = sorted({w for c, w in list(self._recent_warnings) if now - c <= horizon})
        if rec is None:
            zeros = [0.0] * 6
            return {"t": 0.0, "state": self._state, "xi": zeros, "r": zeros, "u": zeros, "k": zeros,
                    "f": zeros, "pose": pose_to_dict(self._pose), "cond": 0.0, "warnings": warnings,
                    "loop": loop, "run_id": self.run_id, "halt_reason": self._halt_reason,
                    "margins": [[0.0, 0.0]] * 6, "pose_cmd": None, "payload": self._payload.to_document(),
                    "cond_halt": self._cond_halt, "cycle": 0, "motion": None}
        return {"t": rec.t, "state": rec.state, "xi": rec.xi.tolist(), "r": rec.r.tolist(),
                "u": rec.u.tolist(), "k": rec.k.tolist(), "f": rec.f.tolist(), "pose": pose_to_dict(rec.pose),
                "cond": rec.cond, "warnings": warnings, "loop": loop, "run_id": rec.run_id,
                "halt_reason": rec.halt_reason, "margins": rec.margins.tolist(),
                "pose_cmd": pose_to_dict(rec.pose_cmd), "payload": self._payload.to_document(),
                "cond_halt": self._cond_halt, "cycle": rec.cycle, "motion": self.motion_status()}

    # ---------------------------------------------------------------- scheduling
    def run_realtime(self, stop: threading.Event, max_cycles: int | None = None,
                     period: float | None = None) -> None:
        """Run cycles on absolute deadlines at cfg.control.rate_hz until `stop` is set.

        A cycle that starts more than one period late counts as an overrun; the schedule then
        skips the missed deadlines instead of bursting to catch up (the lateness recorded is the
        real one, against the deadline that was missed). A cycle that starts more than
        ``safety.stall_periods`` control periods late is a stall: it halts an active run (and
        is counted otherwise). `period` (s of wall time) overrides the schedule for a simulator
        run faster than real time; the control period of the computation stays 1/rate_hz.
        Faster than real time there is no stall detection: the simulated plant advances only
        when the loop reads it, so a late cycle delays simulated time with it and nothing is
        left driven meanwhile (at real time the simulator stands for the platform, and a stall
        halts as it would on hardware).
        """
        period = self.dt if period is None else float(period)
        self._wall_period = period
        real_time = period >= self.dt * (1.0 - 1e-9)
        self._stall_after_s = self.cfg.safety.stall_periods * period if real_time else None
        self._prev_t_frame = None
        self._prev_seq = None
        t0 = time.perf_counter()
        n = 0
        try:
            while not stop.is_set() and (max_cycles is None or n < max_cycles):
                if getattr(self.driver, "paces_cycle", False):   # may change once the device answers
                    # The device's clock sets the cycle: read() returns at frame arrival. Jitter
                    # is the arrival's lateness after one period from the previous one (step()
                    # judges a stall from it); a gap of more than 1.5 periods is an overrun.
                    self._guarded_step()
                    start = self._t_frame
                    last = self._timing.last_start
                    expected = start if last is None else last + period
                    if last is not None and start - last > 1.5 * period:
                        self._timing.overruns += 1
                    self._timing.note(start, expected)
                    n += 1
                    continue
                deadline = t0 + n * period
                now = time.perf_counter()
                if deadline > now:
                    time.sleep(deadline - now)
                    now = time.perf_counter()
                self._timing.note(now, deadline)
                late = now - deadline
                if late > period:
                    self._timing.overruns += 1
                    n += int(late // period)   # skip the missed deadlines; no burst
                self._late_s = late
                self._guarded_step()
                n += 1
        finally:
            self._wall_period = None
            self._stall_after_s = None
            self._late_s = 0.0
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
            if self._state == "halted":
                self._halt_request = None
                return
            reason = self._halt_request or (f"internal error in the control cycle ({cause}); valves "
                                            f"closed; reset to continue")
            log.warning("halt: %s", reason)
            self._halt_reason = reason
            self._state = "halted"
            self._halt_request = None
            run = self._run
            xi = self._last_xi()
            zeros = np.zeros(6)
            rec = CycleRecord(run_id=run.spec.run_id if run is not None else self._last_run_id,
                              cycle=self._cycle, t=self._run_time(run) if run is not None else 0.0,
                              state="halted", r=zeros, xi=xi, u=zeros, k=zeros, f=zeros,
                              pose=self._pose.copy(), cond=0.0, margins=np.zeros((6, 2)), pose_cmd=None,
                              halt_reason=reason)
            if run is not None:
                if self.record_sink is not None:
                    try:
                        self.record_sink(rec)
                    except Exception:
                        log.exception("record sink failed for the halt cycle")
                self._finish_run("halted")
            self._latest = rec

    def _run_time(self, run: _Run) -> float:
        """Trajectory time of the current cycle, s (negative before the running phase)."""
        if run.running_start_cycle is not None:
            return (self._cycle - run.running_start_cycle) * self.dt
        return (self._cycle - run.start_cycle - run.initial_test_cycles - run.homing_cycles) * self.dt

    # ---------------------------------------------------------------- one cycle
    def step(self) -> CycleRecord:
        """Run one control cycle now and return its record."""
        self._cycle += 1
        cycle = self._cycle
        frame = self.driver.read()
        self._t_frame = t_frame = time.perf_counter()
        fault: str | None = None
        warnings: list[str] = []

        # 0. Was the loop stalled? Judged before anything of this cycle is written.
        stall = self._stall_check(t_frame, frame)

        # 1. Volts → ξ, with sensor checks. A single missing frame holds the last values.
        xi, fault, hold = self._measure(frame)
        if stall is not None:
            fault = stall

        # 2. Orientation and position.
        if fault is None and not hold:
            fault = self._estimate(frame, xi)

        # 3. Statics and cond(D).
        f = np.zeros(6)
        cond = float("nan")
        margins = np.zeros((6, 2))
        if fault is None:
            try:
                res = static_forces(self._statics, self._pose)
                f, cond = res.f_p, res.cond
                push, pull = load_margins(f, self.cfg.actuator)
                margins = np.stack([push, pull], axis=1)
            except SingularConfiguration as exc:
                fault = f"singular configuration: {exc}"
                cond = exc.cond
        if fault is None:
            if cond > self._cond_halt:
                fault = f"cond(D) = {cond:.1f} above the halt threshold {self._cond_halt:g}"
            else:
                self._cond_hist.append(cond)
                if len(self._cond_hist) >= 2:
                    rate = (self._cond_hist[-1] - self._cond_hist[0]) / ((len(self._cond_hist) - 1) * self.dt)
                    if rate > self._cond_rate_warn:
                        warnings.append(f"cond(D) rising at {rate:.0f}/s (warning above {self._cond_rate_warn:g}/s)")
            if fault is None and np.any(margins <= 0):
                i, j = np.argwhere(margins <= 0)[0]
                fault = (f"link {i + 1} load margin {'push' if j == 0 else 'pull'} "
                         f"{margins[i, j]:.2f} kgf <= 0")

        with self._lock:
            # 4. State transitions; a halt request is honoured before anything is written.
            # `state` and `halt_reason` are read without the lock: the reason is set before the
            # state, and the request cleared only after both, so a reader never sees a gap.
            if self._halt_request is not None:
                fault = self._halt_request
            if fault is not None and self._state != "halted":
                log.warning("halt: %s", fault)
                self._halt_reason = fault
                self._state = "halted"
            self._halt_request = None
            self._advance_state()

            # 5. Reference, gains, valves.
            r, k, u, pose_cmd, t = self._control(xi, f, warnings)
            if self._state != "halted" and not np.all(np.isfinite(u)):
                self._halt_reason = "non-finite valve command (internal error)"
                self._state = "halted"
            if self._state == "halted":
                # Every cycle while latched: the valves closed and (hardware) disabled, which also
                # keeps the I/O unit's watchdog fed with an explicit "off".
                u = np.zeros(6)
                self.driver.safe()
            else:
                self.driver.write(u)
            run = self._run
            # A record names its run; between runs, the last one (so a frame never pairs a new
            # run's id with the previous run's state).
            rec = CycleRecord(run_id=run.spec.run_id if run is not None else self._last_run_id, cycle=cycle, t=t,
                              state=self._state, r=r, xi=xi, u=u, k=k, f=f, pose=self._pose.copy(),
                              cond=cond if math.isfinite(cond) else 0.0, margins=margins,
                              pose_cmd=pose_cmd, warnings=tuple(warnings), halt_reason=self._halt_reason)
            for w in warnings:
                self._recent_warnings.append((cycle, w))
            if run is not None:
                self._accumulate(run, rec)
                if self.record_sink is not None:
                    self.record_sink(rec)
                if self._state in ("done", "halted"):
                    self._finish_run(self._state)
            self._latest = rec
        return rec

    # ---------------------------------------------------------------- cycle parts
    def _measure(self, frame: SensorFrame) -> tuple[np.ndarray, str | None, bool]:
        """ξ (cm) from the LVDT volts, a fault (or None), and whether to hold the last values."""
        cfg = self.cfg
        stroke = cfg.links.max_length_cm - cfg.links.retracted_length_cm
        tol = (cfg.links.length_tolerance_cm + cfg.safety.sensor_range_margin_cm
               + (cfg.links.retracted_length_cm - cfg.links.min_length_cm))
        if frame.lost:
            self._frames_lost += frame.lost
            if self._run is not None:
                self._run.frames_lost += frame.lost
        if frame.fault:
            return self._last_xi(), frame.fault, False
        if not frame.valid:
            self._lost_in_row += 1
            if self._lost_in_row >= cfg.safety.max_lost_frames:
                return self._last_xi(), f"lost I/O frames: {self._lost_in_row} cycles without a sensor frame", False
            if self._latest is not None:
                return self._last_xi(), None, True
            return np.zeros(6), "no sensor frame from the I/O unit", False
        # A valid frame reports the whole gap since the previous one (timeouts included).
        self._lost_in_row = frame.lost
        if self._lost_in_row >= cfg.safety.max_lost_frames:
            return self._last_xi(), f"lost I/O frames: {self._lost_in_row} consecutive frames missing", False
        lv = np.asarray(frame.lvdt_v, dtype=float)
        gv = np.asarray(frame.gyro_v, dtype=float)
        if lv.shape != (6,) or gv.shape != (3,):
            return self._last_xi(), f"malformed sensor frame (lvdt {lv.shape}, gyro {gv.shape})", False
        if not np.all(np.isfinite(lv)):
            i = int(np.argmax(~np.isfinite(lv)))
            return self._last_xi(), f"LVDT {i + 1} reads a non-finite value ({lv[i]})", False
        if not np.all(np.isfinite(gv)):
            i = int(np.argmax(~np.isfinite(gv)))
            return self._last_xi(), f"gyro {'PQR'[i]} reads a non-finite value ({gv[i]})", False
        xi = lv / cfg.sensors.lvdt_v_per_cm
        for i in range(6):
            if xi[i] < -tol or xi[i] > stroke + tol:
                return xi, (f"link {i + 1} length {xi[i] + cfg.links.retracted_length_cm:.3f} cm out of range "
                            f"[{cfg.links.min_length_cm}, {cfg.links.max_length_cm}] cm (LVDT {lv[i]:.3f} V)"), False
        fs = cfg.sensors.gyro_full_scale_v
        if np.any(np.abs(gv) >= fs):
            i = int(np.argmax(np.abs(gv) >= fs))
            return xi, f"gyro {'PQR'[i]} saturated ({gv[i]:.3f} V, range ±{fs} V)", False
        jump = self._jump_check(lv, gv)
        if jump is not None:
            return xi, jump, False
        n_stuck = cfg.safety.stuck_sensor_cycles
        if n_stuck and self._last_lvdt is not None and self._latest is not None:
            driven = np.abs(self._latest.u) > cfg.safety.stuck_sensor_min_v
            same = (lv == self._last_lvdt) & driven
            self._stuck = np.where(same, self._stuck + 1, 0)
            if np.any(self._stuck >= n_stuck):
                i = int(np.argmax(self._stuck >= n_stuck))
                self._last_lvdt = lv
                return xi, f"LVDT {i + 1} stuck at {lv[i]:.4f} V for {self._stuck[i]} cycles while driven", False
        self._last_lvdt = lv
        self._last_lvdt_cycle = self._cycle
        return xi, None, False

    def _stall_check(self, t_frame: float, frame: SensorFrame) -> str | None:
        """The stall fault of this cycle, or None. Under run_realtime only: a cycle that starts
        more than ``stall_periods`` control periods late.

        On deadlines of its own, the lateness is the cycle's start after its deadline. When the
        device paces the cycle (one frame per period, the newest returned), the loop was late by
        the frames that arrived while it was not reading (the sequence numbers skipped since the
        previous frame, less those the driver reports lost on the way), and at most by the time
        since the previous frame's arrival. A device that is late, silent or sends a burst is
        not a stall of the loop (the lost-frame check judges it).
        """
        limit = self._stall_after_s
        prev, self._prev_t_frame = self._prev_t_frame, t_frame
        prev_seq, self._prev_seq = self._prev_seq, (frame.seq if frame.valid else self._prev_seq)
        if limit is None:
            return None
        if getattr(self.driver, "paces_cycle", False):
            if prev is None or prev_seq is None or not frame.valid:
                return None
            skipped = int(frame.seq) - int(prev_seq) - 1 - max(0, int(frame.lost))
            late = min(skipped * self._wall_period, t_frame - prev - self._wall_period)
            detail = f"{skipped} frames of the I/O unit arrived meanwhile; "
        else:
            late, self._late_s = self._late_s, 0.0
            detail = ""
        run = self._run
        if run is not None:
            run.late_max = max(run.late_max, late)
        if late <= limit:
            return None
        self._timing.stalls += 1
        if run is not None:
            run.stalls += 1
        what = (f"control loop stalled: cycle started {late * 1e3:.0f} ms late "
                f"({detail}limit {limit * 1e3:.0f} ms, {self.cfg.safety.stall_periods:g} control periods)")
        if self._state in ACTIVE_STATES:
            return what
        self._log_throttled("stall", logging.WARNING, "%s; no run active, nothing halted", what)
        return None

    def _jump_check(self, lv: np.ndarray, gv: np.ndarray) -> str | None:
        """A reading that changed more in one cycle than the platform can move: an LVDT jump
        (beyond the fastest valve-driven link speed), or, while the valves are driven, a gyro
        step beyond ``safety.gyro_step_dps`` (a bias jump). Records the readings it judged."""
        cfg = self.cfg
        out = None
        last_lv = self._last_lvdt
        if last_lv is not None:
            periods = max(1, self._cycle - self._last_lvdt_cycle)
            limit_cm = (cfg.safety.lvdt_jump_factor * self._v_link_max * self.dt * periods
                        + cfg.safety.sensor_range_margin_cm)
            dv = np.abs(lv - last_lv)
            i = int(dv.argmax())     # argmax and one element: cheaper than a max() reduction
            if dv[i] > limit_cm * cfg.sensors.lvdt_v_per_cm:
                out = (f"LVDT {i + 1} jumped by {dv[i] / cfg.sensors.lvdt_v_per_cm:.3f} cm in {periods} cycle(s) "
                       f"({last_lv[i]:.3f} V → {lv[i]:.3f} V; the links can move at most {limit_cm:.3f} cm): "
                       f"dropout or sensor fault")
        last_gv = self._last_gyro
        if (out is None and last_gv is not None and self._state in ("homing", "running")
                and self._cycle - self._last_gyro_cycle == 1):
            step = np.abs(gv - last_gv)
            i = int(step.argmax())
            if step[i] * self._gyro_dps_per_v > cfg.safety.gyro_step_dps:
                out = (f"gyro {GYRO_AXES[i]} jumped by {step[i] * self._gyro_dps_per_v:.1f} °/s in one cycle "
                       f"({last_gv[i]:.4f} V → {gv[i]:.4f} V; limit {cfg.safety.gyro_step_dps:g} °/s): "
                       f"bias jump or sensor fault")
        self._last_gyro = gv
        self._last_gyro_cycle = self._cycle
        return out

    def _last_xi(self) -> np.ndarray:
        return self._latest.xi.copy() if self._latest is not None else np.zeros(6)

    def _estimate(self, frame: SensorFrame, xi: np.ndarray) -> str | None:
        lengths = xi + self.cfg.links.retracted_length_cm
        if not self._pose_known:
            try:
                res = forward_kinematics(self.geom, lengths, guess=self._pose)
            except ControlCoreError as exc:
                return f"cannot estimate the pose from the LVDTs: {exc}"
            self._pose = res.pose
            self.gyro.reset(res.pose[3:])
            self._pose_known = True
            return None
        state = self._state
        if state == "initial_test":
            self.gyro.add_bias_sample(frame.gyro_v)
            return None  # at rest: keep the pose
        if state in ("idle", "done", "halted", "parked") and not self._run:
            # Not driving: full FK on the LVDTs keeps the estimate without gyro drift.
            try:
                res = forward_kinematics(self.geom, lengths, guess=self._pose, max_iter=10)
                self._pose = res.pose
                self.gyro.reset(res.pose[3:])
            except ControlCoreError:
                pass
            return None
        # Park, move, hold and stream have no initial test (no gyro bias estimate): their
        # orientation comes from full FK on the LVDTs, which does not drift.
        source = "fk" if state in MOTION_STATES else self.orientation_source
        try:
            if source == "fk":
                res = forward_kinematics(self.geom, lengths, guess=self._pose, max_iter=10)
                self._pose = res.pose
                self.gyro.reset(res.pose[3:])
                return None
            angles = self.gyro.update(frame.gyro_v, self.dt)
            if source == "fusion":
                res = forward_kinematics(self.geom, lengths, guess=self._pose, max_iter=10)
                g = self.cfg.control.fusion_gain
                angles = angles + g * (res.pose[3:] - angles)
                self.gyro.reset(angles)
            R = rotation_matrix(angles[0], angles[1], angles[2])
            pos = self.half_fk.position(lengths, R)
        except (WorkspaceError, ForwardKinematicsError) as exc:
            return f"pose estimate failed: {exc}"
        self._pose = np.concatenate([pos, angles])
        return None

    def _advance_state(self) -> None:
        """State transitions at the start of the control part of a cycle (lock held)."""
        if self._state == "halted":
            self._task = None
            self._pending_motion = None
            return
        if self._pending is not None and self._state in START_STATES:
            spec, tau = self._pending, self._pending_tau
            self._pending = None
            self._task = None
            self._pending_motion = None
            n_init = int(round(self.cfg.control.initial_test_s / self.dt))
            self._run = _Run(spec=spec, tau=tau, start_cycle=self._cycle, initial_test_cycles=n_init,
                             overruns_at_start=self._timing.overruns)
            self._last_run_id = spec.run_id
            self.gyro.finish_initial_test()  # discard stale samples
            self.gyro.bias_v = np.zeros(3)
            self._plan_homing(self._run)
            self._state = "initial_test"
            log.info("run %s: initial test (%d cycles)", spec.run_id, n_init)
        if self._pending_motion is not None and self._state in MOTION_STATES and self._pose_known:
            self._create_task(*self._pending_motion)
            self._pending_motion = None
        if self._task is not None and self._state == "streaming":
            self._stream_watchdog(self._task)
        run = self._run
        if run is None:
            return
        elapsed = self._cycle - run.start_cycle
        if self._state == "initial_test" and elapsed >= run.initial_test_cycles:
            bias = self.gyro.finish_initial_test()
            log.info("run %s: gyro bias %s V; homing (%d cycles)", run.spec.run_id, np.round(bias, 5), run.homing_cycles)
            # Re-plan from the pose at rest now (the estimate did not move; the plan made at the
            # start of the run gave the trajectory time of the initial test).
            self._plan_homing(run)
            self._state = "homing"
        if self._state == "homing" and elapsed >= run.initial_test_cycles + run.homing_cycles:
            self._state = "running"
            run.running_start_cycle = self._cycle
        if self._state == "running":
            t = (self._cycle - run.running_start_cycle) * self.dt
            if t > run.spec.trajectory.duration + 1e-9:
                self._state = "done"

    def _stream_watchdog(self, task: MotionTask) -> None:
        """Stream loss: no target for stream_timeout_ms → hold in place; for stream_park_s → park."""
        m, counters = self.cfg.motion, task.stream
        if hold_due(counters, self._cycle, self.dt, m.stream_park_s):
            log.warning("stream lost for %.1f s: parking", m.stream_park_s)
            self._recent_warnings.append((self._cycle, f"stream lost for {m.stream_park_s:g} s: parking"))
            park = pose_from_config(m.park_pose)
            self._task = MotionTask.create("park", self.cfg, self.geom, self._envelope, task.generator.pose, park,
                                           "computed_force", self.cfg.control.k_star, task.tau, 1.0,
                                           "to the park pose (stream lost)")
            self._state = "parking"
        elif not counters.held and hold_due(counters, self._cycle, self.dt, m.stream_timeout_ms / 1000):
            counters.held = True
            task.retarget(task.generator.pose)
            self._recent_warnings.append((self._cycle, f"stream: no target for {m.stream_timeout_ms:g} ms; holding"))

    def _plan_homing(self, run: _Run) -> None:
        """The homing move: the online generator from the pose at rest to the trajectory's first
        pose, within the motion limits, lasting at least ``homing_min_s``."""
        start = self._pose.copy()
        target = np.asarray(run.spec.trajectory.pose_at(0.0), dtype=float)
        gen = MotionGenerator(self._limits.scaled(self.cfg.motion.homing_speed_scale), self.dt)
        gen.reset(start)
        gen.set_target(target)
        duration = max(self.cfg.control.homing_min_s, gen.planned_duration())
        run.homing_from, run.homing_to, run.homing = start, target, gen
        run.homing_cycles = int(math.ceil(duration / self.dt - 1e-9))

    def _control(self, xi: np.ndarray, f: np.ndarray, warnings: list[str]):
        """Reference, gains and valve voltages for the current state (lock held)."""
        run = self._run
        zeros = np.zeros(6)
        if self._task is not None and self._state in MOTION_STATES:
            return self._control_motion(self._task, xi, f, warnings)
        if run is None or self._state not in ("initial_test", "homing", "running", "done", "halted"):
            return zeros, zeros, zeros, None, 0.0
        elapsed = self._cycle - run.start_cycle
        n_before_running = run.initial_test_cycles + run.homing_cycles
        if run.running_start_cycle is not None:
            t = (self._cycle - run.running_start_cycle) * self.dt
        else:
            t = (elapsed - n_before_running) * self.dt
        retracted = self.cfg.links.retracted_length_cm
        if self._state == "homing":
            pose_cmd = run.homing.step().pose
        elif self._state in ("running", "done"):
            pose_cmd = np.asarray(run.spec.trajectory.pose_at(min(max(t, 0.0), run.spec.trajectory.duration)), dtype=float)
        else:
            pose_cmd = run.homing_from if run.homing_from is not None else self._pose.copy()
        r = inverse_kinematics(self.geom, pose_cmd) - retracted
        if self._state not in ("homing", "running"):
            return r, zeros, zeros, pose_cmd, t
        k, u, saturated = self._valves(run.spec.controller, run.spec.gain, run.tau, r - xi, f, warnings)
        if k is None:
            return r, zeros, zeros, pose_cmd, t
        run.saturated_cycles += saturated
        return r, k, u, pose_cmd, t

    def _valves(self, controller: str, gain: float, tau: float | None, e: np.ndarray, f: np.ndarray,
                warnings: list[str]):
        """Gains k (V/cm), valve voltages u = k·e (V) saturated at ±u_max, and whether it saturated;
        (None, None, False) after a load-margin fault (the loop is then halted with its reason)."""
        if controller == "constant":
            k = np.full(6, float(gain))
        else:
            try:
                k = computed_force_gain(tau, f, e, self.cfg.actuator)
            except LoadMarginFault as exc:
                self._halt_reason = f"load margin fault: {exc}"
                self._state = "halted"
                return None, None, False
        u = k * e
        u_max = self.cfg.actuator.u_max_v
        sat = np.abs(u) > u_max
        if np.any(sat):
            # The amplifier's input range is a physical limit: the command is saturated there,
            # and the operator is told (a warning each cycle it happens).
            u = np.clip(u, -u_max, u_max)
            warnings.append("valve saturated on link(s) " + ",".join(str(i + 1) for i in np.flatnonzero(sat)))
            return k, u, True
        return k, u, False

    def _control_motion(self, task: MotionTask, xi: np.ndarray, f: np.ndarray, warnings: list[str]):
        """Park, move, hold or stream: one generator step through the envelope, then the valves."""
        zeros = np.zeros(6)
        pose_cmd = task.reference(warnings)
        r = inverse_kinematics(self.geom, pose_cmd) - self.cfg.links.retracted_length_cm
        k, u, _ = self._valves(task.controller, task.gain, task.tau, r - xi, f, warnings)
        if k is None:
            self._task = None
            return r, zeros, zeros, pose_cmd, 0.0
        if task.kind in ("park", "move") and task.settled(r, xi, self.cfg.motion.settle_tolerance_cm):
            if task.kind == "park":
                self._task = None
                self._state = "parked"
                log.info("parked")
                return r, zeros, zeros, pose_cmd, 0.0
            task.kind, task.label = "hold", "holding"
            self._state = "holding"
            log.info("holding")
        return r, k, u, pose_cmd, 0.0

    def _accumulate(self, run: _Run, rec: CycleRecord) -> None:
        if rec.state != "running" or rec.pose_cmd is None:
            return
        run.cycles_running += 1
        run.spread_max = max(run.spread_max, float(rec.xi.max() - rec.xi.min()))
        err = rec.pose - rec.pose_cmd
        err[3:] = np.degrees(err[3:])
        run.max_abs_pose_error = np.maximum(run.max_abs_pose_error, np.abs(err))
        run.max_link_error = max(run.max_link_error, float(np.max(np.abs(rec.r - rec.xi))))
        run.cond_max = max(run.cond_max, rec.cond)
        run.warnings += len(rec.warnings)

    def _finish_run(self, status: str) -> None:
        run = self._run
        if run is None:
            return
        self._run = None
        cycles = self._cycle - run.start_cycle + 1
        timing = self._timing.recent(cycles)
        timing["period_ms"] = self.timing()["period_ms"]
        timing["overruns"] = self._timing.overruns - run.overruns_at_start
        timing["stalls"] = run.stalls
        timing["jitter_ms_max"] = max(timing["jitter_ms_max"], run.late_max * 1e3)
        metrics = {
            "status": status,
            "halt_reason": self._halt_reason if status == "halted" else None,
            "controller": run.spec.controller,
            "gain": run.spec.gain if run.spec.controller == "constant" else None,
            "tau": run.tau,
            "orientation_source": self.orientation_source,
            "spread_max_cm": run.spread_max,
            "max_abs_error": dict(zip(POSE_NAMES, run.max_abs_pose_error.tolist())),
            "max_link_error_cm": run.max_link_error,
            "cond_max": run.cond_max,
            "cycles_running": run.cycles_running,
            "saturated_cycles": run.saturated_cycles,
            "warnings": run.warnings,
            "frames_lost": run.frames_lost,
            "cycles": cycles,
            # over this run's cycles (p50/p99 over its last minute at most; max and counts exact)
            "loop": {k: timing[k] for k in ("period_ms", "jitter_ms_p50", "jitter_ms_p99", "jitter_ms_max",
                                            "overruns", "stalls")},
        }
        self._metrics[run.spec.run_id] = metrics
        log.info("run %s %s: spread %.4f cm", run.spec.run_id, status, run.spread_max)
        if self.on_run_end is not None:
            try:
                self.on_run_end(run.spec.run_id, status, metrics)
            except Exception:
                log.exception("on_run_end callback failed")
