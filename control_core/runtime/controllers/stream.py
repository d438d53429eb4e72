"""Streaming: following streamed targets (from ``holding``) through the envelope.

A target outside the envelope is not followed (the last admissible one is kept) and counted as
limited; one from another source than the bound one is refused. Stream loss: no target for
``motion.stream_timeout_ms`` → hold in place; for ``motion.stream_park_s`` → park (STREAM_LOST,
the park's own computed-force law, the :class:`~.park.ParkController` takes over)."""
from __future__ import annotations

import logging

import numpy as np

from ...control.laws import Controller
from ..modes import StreamCounters, hold_due, is_finite_pose, pose_from_config, stream_rate
from ..states import Event, StateError
from .base import Command, ControllerContext, CycleInput, LoopController, motion_law, motion_tau
from .park import ParkController
from .path import MotionPath, follow, motion_status

__all__ = ["StreamController"]

log = logging.getLogger("control_core.runtime.loop")


class StreamController(LoopController):
    kind = "stream"

    def __init__(self, ctx: ControllerContext, path: MotionPath, law: Controller, tau: float,
                 source: str | None, cycle: int):
        self.ctx, self.path, self.law, self.tau = ctx, path, law, tau
        # A new stream: a new source (the named one, else the first sender) and counts.
        self.counters = StreamCounters(source=source, named=source is not None, last_cycle=cycle)

    def update(self, inp: CycleInput) -> Command:
        ctx, counters = self.ctx, self.counters
        m = ctx.cfg.motion
        if hold_due(counters, inp.cycle, ctx.dt, m.stream_park_s):
            log.warning("stream lost for %.1f s: parking", m.stream_park_s)
            ctx.notes.append((inp.cycle, f"stream lost for {m.stream_park_s:g} s: parking"))
            park = self._park()
            ctx.sm.fire(Event.STREAM_LOST)
            cmd = park.update(inp)
            cmd.successor = park
            return cmd
        if not counters.held and hold_due(counters, inp.cycle, ctx.dt, m.stream_timeout_ms / 1000):
            counters.held = True
            self.path.retarget(self.path.pose)
            ctx.notes.append((inp.cycle, f"stream: no target for {m.stream_timeout_ms:g} ms; holding"))
        return follow(ctx, self.path, self.law, inp)

    def _park(self) -> ParkController:
        """The park after a lost stream: a mode change, the park's own law (τ of (49)), not the stream's."""
        ctx = self.ctx
        start, park = self.path.pose, pose_from_config(ctx.cfg.motion.park_pose)
        tau = motion_tau(ctx, start, park)
        path = MotionPath.create(ctx.cfg, ctx.geom, ctx.envelope, start, park, park=True)
        path.feedforward = self.path.feedforward
        return ParkController(ctx, path, motion_law(ctx, tau), tau, "to the park pose (stream lost)")

    def target(self, pose: np.ndarray, source: str, cycle: int) -> dict:
        """One streamed target (cm, rad) from ``source`` (ControlLoop.stream_target)."""
        counters = self.counters
        if counters.source is None:
            counters.source = source
        elif source != counters.source:
            counters.dropped += 1
            raise StateError(f"a stream from {counters.source} is active; {source} refused")
        counters.received += 1
        stream_rate(counters, cycle, self.ctx.dt)
        if not is_finite_pose(pose):
            counters.dropped += 1
            return {"followed": False, "reason": "target is not 6 finite numbers"}
        verdict = self.path.admissible(np.asarray(pose, float))
        if not verdict.ok:
            counters.limited += 1
            self.ctx.notes.append((cycle, f"stream target not followed: {verdict.message}"))
            return {"followed": False, "reason": verdict.message}
        counters.held = False
        self.path.retarget(pose)
        return {"followed": True, "reason": None}

    def accept(self, source: str | None) -> str | None:
        """Follow ``source`` from now on (None: the first sender); returns the source given up."""
        counters = self.counters
        old = counters.source
        counters.source, counters.named = source, source is not None
        log.info("stream source %s → %s", old, source or "the next sender")
        return old

    def status(self) -> dict:
        return {**motion_status("stream", "streaming", self.path, self.law), "stream": self.counters.as_dict()}
