"""The loop's cycle pipeline before control: read (volts → ξ), the sensor rules, the stall rule,
the pose estimate, and the statics (static forces, cond(D), load margins) with their rules.

The rules are reached by name (:class:`Rules`), never by position. The statics of a pose held
over (the estimator keeps the same pose object) are reused from :class:`StaticsCache`.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..hardware.interface import Driver, SensorFrame
from ..errors import SingularConfiguration
from ..control.estimator import PoseEstimator
from ..model.hydraulics import load_margins
from ..safety.rules import (SENSOR_RULES, STATICS_RULES, CondHalt, CondRate, CycleData, LostFrames, Rule, SensorValues,
                        Stall, Standstill, build_rules)
from .scheduler import LOG_REPEAT_S, LogThrottle, Scheduler, Timing
from .states import ACTIVE_STATES, MOTION_STATES, RESTING_STATES
from ..model.statics import StaticsModel, static_forces

__all__ = ["Pipeline", "Rules", "StaticsCache", "log_throttled"]

log = logging.getLogger("control_core.runtime.loop")


def log_throttled(throttle: LogThrottle, key: object, level: int, msg: str, *args, exc_info: bool = False) -> None:
    """Log once, then at most a summary of the repeats every ``LOG_REPEAT_S``."""
    repeats = throttle.check(key)
    if repeats is None:
        return
    if repeats:
        log.log(level, msg + " (%d more times in the last %.0f s)", *args, repeats, LOG_REPEAT_S)
    else:
        log.log(level, msg, *args, exc_info=exc_info)


@dataclass(frozen=True)
class StaticsCache:
    """The statics of the last pose computed: the pose and model objects they belong to, f (kgf),
    cond(D) and the (6, 2) load margins (kgf)."""

    pose: np.ndarray
    model: StaticsModel
    f: np.ndarray
    cond: float
    margins: np.ndarray


@dataclass(frozen=True)
class Rules:
    """The on-line rules by stage, and by name the ones the loop tunes or asks."""

    sensor: tuple[Rule, ...]
    statics: tuple[Rule, ...]
    lost: LostFrames
    stall: Stall
    values: SensorValues
    standstill: Standstill
    cond_halt: CondHalt
    cond_rate: CondRate

    @classmethod
    def build(cls, cfg: Config, dt: float) -> "Rules":
        sensor, statics = tuple(build_rules(SENSOR_RULES, cfg, dt)), tuple(build_rules(STATICS_RULES, cfg, dt))

        def named(kind: type) -> Rule:
            return next(r for r in (*sensor, *statics) if isinstance(r, kind))

        return cls(sensor, statics, LostFrames(cfg, dt), Stall(cfg, dt), named(SensorValues), named(Standstill),
                   named(CondHalt), named(CondRate))

    def reset(self) -> None:
        for rule in (*self.sensor, *self.statics, self.lost):
            rule.reset()


class Pipeline:
    """Read, sensor rules, stall, estimate and statics of one cycle (the loop's thread only)."""

    def __init__(self, cfg: Config, driver: Driver, estimator: PoseEstimator, scheduler: Scheduler,
                 timing: Timing, statics: StaticsModel, dt: float):
        self.cfg, self.driver, self.estimator, self.scheduler, self.timing = cfg, driver, estimator, scheduler, timing
        self.dt = dt
        self.statics = statics
        self.rules = Rules.build(cfg, dt)
        # Shape and finiteness first (nothing to convert otherwise), then the others in their order.
        self.first_sensor_rule = self.rules.values
        self.other_sensor_rules = tuple(r for r in self.rules.sensor if r is not self.first_sensor_rule)
        self.cache: StaticsCache | None = None
        self.frames_lost = 0
        self.throttle = LogThrottle()
        self._retracted = cfg.links.retracted_length_cm
        self._v_per_cm = cfg.sensors.lvdt_v_per_cm

    def read(self, frame: SensorFrame, c: CycleData, latest, run) -> tuple[np.ndarray, str | None, bool]:
        """ξ (cm) from the LVDT volts, a fault (or None), and whether to hold the last values."""
        if frame.lost:
            self.frames_lost += frame.lost
            if run is not None:
                run.metrics.frames_lost += frame.lost
        last_xi = latest.xi.copy if latest is not None else _zeros6
        if frame.fault:
            return last_xi(), frame.fault, False
        lost = self.rules.lost.check_frame(frame.valid, frame.lost)
        if not frame.valid:
            if lost is None and latest is not None:
                return last_xi(), None, True
            return (last_xi(), lost, False) if lost else (np.zeros(6), "no sensor frame from the I/O unit", False)
        if lost is not None:
            return last_xi(), lost, False
        c.lv = lv = np.asarray(frame.lvdt_v, dtype=float)
        c.gv = gv = np.asarray(frame.gyro_v, dtype=float)
        c.lv_list, c.gv_list = lv.tolist(), gv.tolist()
        fault = self.first_sensor_rule.check(c)     # shape and finiteness: nothing to convert otherwise
        if fault is not None:
            return last_xi(), fault, False
        xi = lv / self._v_per_cm
        c.xi_list = xi.tolist()
        c.u_last = latest.u if latest is not None else None
        for rule in self.other_sensor_rules:
            fault = rule.check(c)
            if fault is not None:
                return xi, fault, False
        return xi, None, False

    def stall(self, t_frame: float, frame: SensorFrame, run, state: str) -> str | None:
        """The stall fault of this cycle, or None (under the real-time schedule only)."""
        sched = self.scheduler
        wall = sched.wall_period
        paced = getattr(self.driver, "paces_cycle", False) if wall is not None else False
        stall = self.rules.stall
        late, detail = stall.lateness(t_frame, frame.valid, frame.seq, frame.lost, paced,
                                      wall if wall is not None else self.dt,
                                      sched.take_lateness() if wall is not None and not paced else 0.0)
        if wall is None or not sched.real_time or late is None:
            return None
        if run is not None:
            run.metrics.note_lateness(late)
        limit = stall.limit(wall)
        if late <= limit:
            return None
        self.timing.stalls += 1
        if run is not None:
            run.metrics.stalls += 1
        what = stall.describe(late, limit, detail)
        if state in ACTIVE_STATES:
            return what
        log_throttled(self.throttle, "stall", logging.WARNING, "%s; no run active, nothing halted", what)
        return None

    def estimate(self, frame: SensorFrame, xi: np.ndarray, state: str, in_run: bool) -> str | None:
        if state == "initial_test":
            mode = "bias"
        elif state in RESTING_STATES and not in_run:
            mode = "rest"
        elif state in MOTION_STATES:
            mode = "fk"
        else:
            mode = "run"
        return self.estimator.update(frame, xi + self._retracted, mode)

    def statics_stage(self, c: CycleData, fault: str | None):
        """Static forces, cond(D) and load margins of the estimated pose, and the statics rules.

        The estimator keeps the same pose object while the pose is held (the initial test, a
        frame held over): its statics are then those of the previous cycle, not recomputed."""
        if fault is not None:
            return np.zeros(6), float("nan"), np.zeros((6, 2)), fault
        pose, model, last = self.estimator.pose, self.statics, self.cache
        if last is not None and last.pose is pose and last.model is model:
            f, cond, margins = last.f, last.cond, last.margins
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
            self.cache = StaticsCache(pose, model, f, cond, margins)
        c.cond, c.margins = cond, margins
        for rule in self.rules.statics:
            fault = rule.check(c)
            if fault is not None:
                break
        return f, cond, margins, fault


def _zeros6() -> np.ndarray:
    return np.zeros(6)
