"""A trajectory run: ``initial_test`` (held at rest while the gyro bias is averaged) → ``homing``
(the online generator from the pose at rest to the trajectory's first pose, at
``motion.homing_speed_scale``, lasting at least ``control.homing_min_s``) → ``running`` (the
run's reference table) → ``done``. Its metrics accumulate in :class:`~control_core.runtime.metrics.RunMetrics`;
:meth:`RunController.end` closes it."""
from __future__ import annotations

import logging
import math

import numpy as np

from ...control.laws import Controller
from ...model.kinematics import inverse_kinematics, length_jacobian
from ...planning.generator import MotionGenerator, MotionLimits
from ..records import RunSpec
from ...planning.reference import TrajectoryReference
from ..metrics import RunEnd, RunMetrics
from ..states import Event
from .base import Command, ControllerContext, CycleInput, LoopController, rest, valves

__all__ = ["RunController"]

log = logging.getLogger("control_core.runtime.loop")


class RunController(LoopController):
    """The run under way: its request, law, reference table, phase boundaries (cycles), homing
    move and metrics."""

    kind = "run"

    def __init__(self, ctx: ControllerContext, spec: RunSpec, law: Controller, reference: TrajectoryReference):
        self.ctx, self.spec, self.law, self.reference = ctx, spec, law, reference
        self.start_cycle = 0
        self.initial_test_cycles = int(round(ctx.cfg.control.initial_test_s / ctx.dt))
        self.homing_cycles = 0
        self.homing_from: np.ndarray | None = None
        self.r_at_rest: np.ndarray | None = None      # r of homing_from, cm
        self.homing: MotionGenerator | None = None
        self.running_start_cycle: int | None = None
        self.metrics = RunMetrics(ctx.timing.overruns)

    @property
    def run_id(self) -> str:
        return self.spec.run_id

    def on_activate(self, cycle: int) -> None:
        self.start_cycle = cycle
        self.ctx.estimator.start_bias()
        self._plan_homing()
        self.ctx.sm.fire(Event.START_RUN)
        log.info("run %s: initial test (%d cycles)", self.spec.run_id, self.initial_test_cycles)

    def time(self, cycle: int) -> float:
        """Trajectory time of `cycle`, s (negative before the running phase)."""
        dt = self.ctx.dt
        if self.running_start_cycle is not None:
            return (cycle - self.running_start_cycle) * dt
        return (cycle - self.start_cycle - self.initial_test_cycles - self.homing_cycles) * dt

    def _plan_homing(self) -> None:
        """The homing move from the pose at rest to the trajectory's first pose."""
        ctx = self.ctx
        start = ctx.estimator.pose.copy()
        target = np.asarray(self.spec.trajectory.pose_at(0.0), dtype=float)
        gen = MotionGenerator(MotionLimits.from_config(ctx.cfg).scaled(ctx.cfg.motion.homing_speed_scale), ctx.dt)
        gen.reset(start)
        gen.set_target(target)
        duration = max(ctx.cfg.control.homing_min_s, gen.planned_duration())
        self.homing_from, self.homing = start, gen
        self.r_at_rest = inverse_kinematics(ctx.geom, start) - ctx.retracted
        self.r_at_rest.setflags(write=False)   # shared by the records of the cycles at rest
        self.homing_cycles = int(math.ceil(duration / ctx.dt - 1e-9))

    def _advance(self, cycle: int) -> None:
        """The run's transitions at the start of a cycle, through the state machine."""
        sm = self.ctx.sm
        elapsed = cycle - self.start_cycle
        if sm.state == "initial_test" and elapsed >= self.initial_test_cycles:
            bias = self.ctx.estimator.finish_bias()
            log.info("run %s: gyro bias %s V; homing (%d cycles)", self.spec.run_id, np.round(bias, 5),
                     self.homing_cycles)
            # Re-plan from the pose at rest now (the estimate did not move; the plan made at the
            # start of the run gave the trajectory time of the initial test).
            self._plan_homing()
            sm.fire(Event.BIAS_DONE)
        if sm.state == "homing" and elapsed >= self.initial_test_cycles + self.homing_cycles:
            sm.fire(Event.HOMED)
            self.running_start_cycle = cycle
        if sm.state == "running" and self.time(cycle) > self.spec.trajectory.duration + 1e-9:
            sm.fire(Event.TRAJECTORY_END)

    def update(self, inp: CycleInput) -> Command:
        state = self.ctx.sm.state
        if state != "halted":
            self._advance(inp.cycle)
            state = self.ctx.sm.state
        t = self.time(inp.cycle)
        rdot = None
        if state in ("running", "done"):
            n = inp.cycle - self.running_start_cycle
            pose_cmd, r = self.reference.at(n)
            if self.spec.feedforward:
                rdot = self.reference.rate(n)
        elif state == "homing":
            step = self.homing.step()
            pose_cmd = step.pose
            r = inverse_kinematics(self.ctx.geom, pose_cmd) - self.ctx.retracted
            if self.spec.feedforward:
                rdot = length_jacobian(self.ctx.geom, pose_cmd) @ step.velocity
        else:   # at rest before homing (the initial test), or the cycle that halted the run
            pose_cmd, r = self.homing_from, self.r_at_rest
        if state not in ("homing", "running"):
            return rest(r, pose_cmd, t)
        k, u, saturated, fault, u_cmd = valves(self.ctx, self.law, r - inp.xi, inp.f, inp.warnings, rdot)
        if fault is not None:
            return rest(r, pose_cmd, t, fault=fault)
        self.metrics.saturated_cycles += saturated
        return Command(r, k, u, pose_cmd, t, u_cmd=u_cmd)

    def end(self, status: str, cycle: int, halt_reason: str | None, period_ms: float) -> RunEnd:
        """Close the run: its metrics and the run's end (done or halted)."""
        ctx = self.ctx
        cycles = cycle - self.start_cycle + 1
        timing = ctx.timing.recent(cycles)
        acc = self.metrics
        timing["period_ms"] = period_ms
        timing["overruns"] = ctx.timing.overruns - acc.overruns_at_start
        timing["stalls"] = acc.stalls
        timing["jitter_ms_max"] = max(timing["jitter_ms_max"], acc.late_max * 1e3)
        reason = halt_reason if status == "halted" else None
        metrics = acc.result(status, reason, self.law.params(), ctx.estimator.source, cycles, timing)
        log.info("run %s %s: spread %.4f cm", self.spec.run_id, status, acc.spread_max)
        return RunEnd(self.spec.run_id, status, metrics, reason)
