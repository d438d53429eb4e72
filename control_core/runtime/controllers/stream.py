"""Streaming: following streamed targets (from ``holding``) through the envelope.

A target outside the envelope is not followed (the last admissible one is kept) and counted as
limited; one from another source than the bound one is refused. Stream loss: no target for
``motion.stream_timeout_ms`` → stop wherever the platform can stop at the jerk limits (the
generator's velocity interface to zero velocity, never planned back to the pose at the moment
of loss: each DOF moves on in its direction of travel until rest) and hold there; for
``motion.stream_park_s`` → park (STREAM_LOST, the park's own computed-force law, the
:class:`~.park.ParkController` takes over). The stopping path is checked against the envelope
when the stop begins (a note names the first pose that would leave it) and, as every generated
pose, each cycle: a pose that would leave it is not followed, the reference stays at the last
admissible pose along the way.

Latency: each target carries its arrival time (``time.monotonic()`` s, taken where it arrived:
the UDP listener, the websocket; else when the loop takes it); the first cycle that follows it
notes arrival → that cycle in the loop's timing (``motion.stream`` and GET /api/timing)."""
from __future__ import annotations

import logging
import math
import time
from typing import Callable

import numpy as np

from ...control.laws import Controller
from ...planning.stream_follower import StreamFollower
from ..modes import StreamCounters, hold_due, is_finite_pose, pose_from_config, stream_rate
from ..states import Event, StateError
from .base import Command, ControllerContext, CycleInput, LoopController, motion_law, motion_tau
from .park import ParkController
from .path import MotionPath, follow, motion_status

__all__ = ["StreamController"]

log = logging.getLogger("control_core.runtime.loop")

#: The stream telemetry's latency percentiles are over this many most recent targets.
LATENCY_N = 500


class StreamController(LoopController):
    kind = "stream"

    def __init__(self, ctx: ControllerContext, path: MotionPath, law: Controller, tau: float,
                 source: str | None, cycle: int, clock: Callable[[], float] | None = None):
        self.ctx, self.path, self.law, self.tau = ctx, path, law, tau
        self.clock = clock or ctx.clock or time.monotonic   # arrival times and the cycles' "now" (s)
        self.follower = StreamFollower(path.generator, ctx.cfg.motion.stream_timeout_ms / 1000)
        # A new stream: a new source (the named one, else the first sender) and counts.
        self.counters = StreamCounters(source=source, named=source is not None, last_cycle=cycle)
        self._arrived: float | None = None      # the newest target not yet used by a cycle (monotonic s)
        self._at_edge = False                   # stopping before the envelope's edge (noted once)
        self._latency_from = ctx.timing.latency_notes   # this stream's latencies: those noted from here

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
            self._stop(inp.cycle)
            ctx.notes.append((inp.cycle, f"stream: no target for {m.stream_timeout_ms:g} ms; stopping at the "
                                         f"jerk limits and holding"))
        now = self.clock()
        # Where the stream is now, unless held (the stop, then the hold) or before its first target.
        step = None
        if not counters.held and len(self.follower.estimator):
            gen = self.path.generator
            before = (gen.pose, gen.velocity, gen.acceleration)
            step = self.follower.step(now)
            if not self.follower.braking and not self._stoppable():
                # Followed on, the platform could no longer stop inside the envelope (a stream
                # running into its edge): it stops now, from the state before this step.
                gen.set_state(*before, within_limits=False)
                self.follower.brake_now()
                step = gen.step()
                if not self._at_edge:
                    ctx.notes.append((inp.cycle, "stream: following on would leave no room to stop inside the "
                                                 "envelope; stopping at the jerk limits before its edge"))
                self._at_edge = True
            elif not self.follower.braking:
                self._at_edge = False
        cmd = follow(ctx, self.path, self.law, inp, step)
        if self._arrived is not None:
            ctx.timing.note_latency(self.clock() - self._arrived)
            self._arrived = None
        return cmd

    def _stoppable(self) -> bool:
        """A stop from the reference's state (the generator's) comes to rest where a target would be
        admitted (the envelope with its margin)."""
        return self.path.admissible(self.path.generator.stop_pose()).ok

    def _stop(self, cycle: int) -> None:
        """The stream lost: stop where the limits allow (never back), the stopping path checked."""
        path = self.path
        poses = path.generator.stop_path()
        for pose in poses:
            verdict = path.envelope.check(pose, None, path.path_margin)[0]   # as each cycle checks it
            if not verdict.ok:
                self.ctx.notes.append((cycle, f"stream stop: the stopping path would leave the envelope "
                                              f"({verdict.message}); held at the last admissible pose on the way"))
                break
        path.generator.stop()
        path.target = poses[-1].copy()
        path.waypoints = []
        path.finished = False

    def _park(self) -> ParkController:
        """The park after a lost stream: a mode change, the park's own law (τ of (49)), not the stream's."""
        ctx = self.ctx
        start, park = self.path.pose, pose_from_config(ctx.cfg.motion.park_pose)
        tau = motion_tau(ctx, start, park)
        path = MotionPath.create(ctx.cfg, ctx.geom, ctx.envelope, start, park, park=True)
        path.feedforward = self.path.feedforward
        return ParkController(ctx, path, motion_law(ctx, tau), tau, "to the park pose (stream lost)")

    def target(self, pose: np.ndarray, source: str, cycle: int, arrived: float | None = None) -> dict:
        """One streamed target (cm, rad) from ``source`` that arrived at ``arrived`` (monotonic s;
        None: now) (ControlLoop.stream_target). ValueError for an arrival time that is not finite."""
        if arrived is not None and not (isinstance(arrived, (int, float)) and math.isfinite(arrived)):
            raise ValueError(f"arrived: {arrived!r} is not a finite time in s (time.monotonic())")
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
        self._arrived = self.clock() if arrived is None else float(arrived)
        self.path.aim(pose)
        if self.follower.add(self._arrived, np.asarray(pose, float)):
            self.ctx.notes.append((cycle, "stream: a jump (a target beyond the velocity limit from the stream's "
                                          "course); approached from here within the limits"))
        return {"followed": True, "reason": None}

    def accept(self, source: str | None) -> str | None:
        """Follow ``source`` from now on (None: the first sender); returns the source given up."""
        counters = self.counters
        old = counters.source
        counters.source, counters.named = source, source is not None
        log.info("stream source %s → %s", old, source or "the next sender")
        return old

    def status(self) -> dict:
        timing = self.ctx.timing
        mine = min(LATENCY_N, timing.latency_notes - self._latency_from, len(timing.latencies))
        latency = timing.latency(mine) if mine > 0 else timing.latency(0, empty=True)
        stream = {**self.counters.as_dict(), "latency_ms_p50": latency["latency_ms_p50"],
                  "latency_ms_p99": latency["latency_ms_p99"], "latency_n": latency["latency_n"]}
        return {**motion_status("stream", "streaming", self.path, self.law), "stream": stream}
