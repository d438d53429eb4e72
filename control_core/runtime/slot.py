"""The slot of the loop's ONE active controller: what is pending (a run accepted, a motion to
start at the next pose estimate), the activation and deactivation of controllers, the mode
session, and the runs' ids and metrics.

Mode sessions: each mode command (park, engage, move, stream start) starts a session with a new
id (:func:`new_session_id`). It lasts through the hold that follows a move, an engage or a
stream's stop, until the next mode command or a run starts, a halt (the halt record is the
session's last), a park reaching ``parked``, or a reset. Every record of a session carries its
id; its last one ``session_end=True``. When a command or a run ends a session between two
cycles, the session's last record is handed once more, marked as its end.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import secrets
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..config import Config
from ..control.laws import Controller, build_controller
from .modes import is_finite_pose
from ..planning.generator import Envelope
from .records import CycleRecord, RunSpec
from ..planning.reference import TrajectoryReference
from .states import MOTION_STATES, START_STATES, Event, StateError
from .controllers import (ControllerContext, LoopController, MotionPath, MoveController, ParkController,
                          RunController, StreamController)
from .controllers.base import motion_law, motion_tau
from .latch import HaltLatch

__all__ = ["Session", "PendingRun", "PendingMotion", "ControllerSlot", "new_session_id", "check_motion_request",
           "start_refusal"]

_MODE_EVENTS = {"park": Event.PARK, "engage": Event.MOVE, "move": Event.MOVE}

log = logging.getLogger("control_core.runtime.loop")


def new_session_id(kind: str) -> str:
    """``{kind}-{UTC time as %Y%m%dT%H%M%S}-{6 hex digits}``, kind park, engage, move or stream."""
    return f"{kind}-{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{secrets.token_hex(3)}"


@dataclass(frozen=True)
class Session:
    id: str
    kind: str


@dataclass(frozen=True)
class PendingRun:
    """A run accepted by ``start_run``, begun at the next cycle."""

    spec: RunSpec
    law: Controller
    reference: TrajectoryReference


@dataclass(frozen=True)
class PendingMotion:
    """A park or a move asked just after a reset: it starts from the next cycle's pose estimate."""

    park: bool
    target: np.ndarray
    speed_scale: float
    label: str
    feedforward: bool = True


def check_motion_request(kind: str, target, speed_scale, envelope: Envelope, cfg: Config) -> np.ndarray:
    """The target (cm, rad) of a park, engage or move, checked: ValueError naming what is wrong."""
    if not is_finite_pose(target):
        raise ValueError(f"the target pose must be 6 finite numbers, got {target!r}")
    if not (isinstance(speed_scale, (int, float)) and math.isfinite(speed_scale) and 0 < speed_scale <= 1):
        raise ValueError(f"speed_scale must be in (0, 1], got {speed_scale!r}")
    target = np.asarray(target, dtype=float)
    margin = -cfg.links.length_tolerance_cm if kind == "park" else None
    verdict = envelope.check(target, None, margin)[0]
    if not verdict.ok:
        raise ValueError(f"target outside the on-line envelope: {verdict.message}")
    return target


def start_refusal(what: str, state: str, halt_reason: str | None, pending_run: bool) -> str | None:
    """Why a run, park or move cannot start now (None: it can)."""
    if state in START_STATES and not pending_run:
        return None
    why = f" ({halt_reason})" if state == "halted" else ""
    now = "a run is starting" if pending_run and what == "a run" else f"the console is {state}{why}"
    return f"{what} can start only when {', '.join(START_STATES)}; {now}"


def motion_controller(ctx: ControllerContext, start: np.ndarray, want: PendingMotion) -> LoopController:
    """The park or move controller from ``start`` to the wanted target, with the mode's own law."""
    tau = motion_tau(ctx, start, want.target)
    path = MotionPath.create(ctx.cfg, ctx.geom, ctx.envelope, start, want.target, want.speed_scale, want.park)
    path.feedforward = want.feedforward
    kind = ParkController if want.park else MoveController
    return kind(ctx, path, motion_law(ctx, tau), tau, want.label)


class ControllerSlot:
    """The active controller (or None), what is pending, the session, and the runs' ids and metrics."""

    def __init__(self, ctx: ControllerContext, latch: HaltLatch):
        self.ctx, self.latch = ctx, latch
        self.active: LoopController | None = None
        self.run: RunController | None = None
        self.pending: PendingRun | PendingMotion | None = None
        self.session: Session | None = None
        self.last_run_id: str | None = None
        self.metrics: dict[str, dict] = {}

    @property
    def pending_run(self) -> PendingRun | None:
        return self.pending if isinstance(self.pending, PendingRun) else None

    @property
    def run_id(self) -> str | None:
        """The current run, else the one starting, else the last one (None before any run)."""
        run, pending = self.run, self.pending_run
        return run.run_id if run is not None else pending.spec.run_id if pending is not None else self.last_run_id

    def accept_run(self, pending: PendingRun) -> None:
        """A run accepted (lock held), begun at the next cycle; StateError unless START_STATES and no run starting."""
        latch = self.latch
        why = start_refusal("a run", latch.state, latch.current_reason, self.pending_run is not None)
        if why is not None:
            raise StateError(why)
        self.pending = pending

    def dropped(self, count: int) -> None:
        """Targets refused before the loop, counted on the stream under way (if any)."""
        counters = getattr(self.active, "counters", None)
        if counters is not None:
            counters.dropped += count

    def motion_status(self) -> dict | None:
        """The active mode's status (None during a run or at rest) with the session's id."""
        active, session = self.active, self.session
        status = active.status() if active is not None else None
        if status is not None:
            status["session"] = session.id if session is not None else None
        return status

    def switch(self, controller: LoopController | None, cycle: int) -> None:
        """Deactivate the active controller and activate ``controller`` (lock held)."""
        old = self.active
        if old is not None and old is not controller:
            old.on_deactivate()
        self.active = controller
        self.run = controller if isinstance(controller, RunController) else None
        if controller is not None and controller is not old:
            controller.on_activate(cycle)

    def begin_run(self, pending: PendingRun, cycle: int, latest: CycleRecord | None, sink) -> None:
        self.pending = None
        self.end_session(latest, sink)
        run = RunController(self.ctx, pending.spec, pending.law, pending.reference)
        self.last_run_id = pending.spec.run_id
        self.switch(run, cycle)

    def begin_session(self, kind: str, latest: CycleRecord | None, sink) -> None:
        """A mode command: the earlier session ends, a new one starts (lock held)."""
        self.end_session(latest, sink)
        self.session = Session(new_session_id(kind), kind)
        log.info("session %s", self.session.id)

    def end_session(self, latest: CycleRecord | None, sink: Callable[[CycleRecord], None] | None) -> None:
        """End the session between cycles: its last record handed again, marked as its end."""
        session, self.session = self.session, None
        if session is None or latest is None or latest.session != session.id or latest.session_end:
            return
        if sink is not None:
            try:
                sink(dataclasses.replace(latest, session_end=True))
            except Exception:
                log.exception("record sink failed for the end of session %s", session.id)

    def stamp(self, state: str) -> tuple[str | None, bool]:
        """This cycle's session id and whether it is the session's last record (halted, parked)."""
        session = self.session
        if session is None:
            return None, False
        if state == "halted" or state == "parked":
            self.session = None
            return session.id, True
        return session.id, False

    def activate_pending(self, cycle: int, latest: CycleRecord | None, sink) -> None:
        """At the start of a cycle's control part (lock held): a halt drops a motion under way
        (a run stays for its terminal record); a run accepted begins; a motion asked just after a
        reset starts from this cycle's pose estimate."""
        ctx, pending = self.ctx, self.pending
        state = ctx.sm.state
        if state == "halted":
            if isinstance(pending, PendingMotion):
                self.pending = None
            if self.active is not None and self.run is None:
                self.switch(None, cycle)
        elif isinstance(pending, PendingRun):
            if state in START_STATES:
                self.begin_run(pending, cycle, latest, sink)
        elif pending is not None and state in MOTION_STATES and ctx.estimator.known:
            self.pending = None
            self.switch(motion_controller(ctx, ctx.estimator.pose.copy(), pending), cycle)

    def start_motion(self, kind: str, target, speed_scale: float, label: str, cycle: int,
                     latest: CycleRecord | None, sink, feedforward: bool = True) -> None:
        """Park, engage or move (lock held): the target checked against the envelope, the state
        (START_STATES, no run starting) and the mode's own law against ``[limits.controller]``
        before anything changes; then a new session and the controller (or, just after a reset,
        the motion pending for the next cycle's pose estimate). ValueError / StateError."""
        ctx, latch = self.ctx, self.latch
        target = check_motion_request(kind, target, speed_scale, ctx.envelope, ctx.cfg)
        why = start_refusal("park" if kind == "park" else "a move", latch.state, latch.current_reason,
                            self.pending_run is not None)
        if why is not None:
            raise StateError(why)
        path = getattr(self.active, "path", None)
        start = path.pose if path is not None else ctx.estimator.pose
        motion_law(ctx, motion_tau(ctx, start, target))
        if not isinstance(feedforward, bool):
            raise ValueError(f"feedforward must be true or false, got {feedforward!r}")
        want = PendingMotion(kind == "park", target, speed_scale, label, feedforward)
        self.begin_session(kind, latest, sink)
        if ctx.estimator.known:
            self.switch(motion_controller(ctx, start.copy(), want), cycle)
        else:
            self.switch(None, cycle)
            self.pending = want
        ctx.sm.fire(_MODE_EVENTS[kind])
        log.info("%s %s", ctx.sm.state, label)

    def start_mode(self, kind: str, build: Callable[[ControllerContext, np.ndarray], LoopController],
                   cycle: int, latest: CycleRecord | None, sink) -> None:
        """A mode of one's own (lock held): from START_STATES with the pose known, ``build(ctx,
        start)`` makes its controller from the pose where the platform is (it may refuse with
        ValueError, nothing changed); then a new session of ``kind``, the controller active and
        ``moving`` (its controller fires MOVE_SETTLED to hold, or hands the slot back)."""
        ctx = self.ctx
        why = start_refusal(f"a {kind}", self.latch.state, self.latch.current_reason, self.pending_run is not None)
        if why is None and not ctx.estimator.known:
            why = f"a {kind} starts from the estimated pose; the loop has none yet (wait a cycle)"
        if why is not None:
            raise StateError(why)
        path = getattr(self.active, "path", None)
        start = (path.pose if path is not None else ctx.estimator.pose).copy()
        controller = build(ctx, start)
        self.begin_session(kind, latest, sink)
        self.switch(controller, cycle)
        ctx.sm.fire(Event.MOVE)
        log.info("%s: %s", ctx.sm.state, kind)

    def start_stream(self, controller: str, gain, tau, source, cycle: int, latest, sink,
                     feedforward: bool = True) -> None:
        """holding → streaming: the stream's law from this request and the defaults (lock held)."""
        ctx, hold, state = self.ctx, self.active, self.latch.state
        if state != "holding" or not isinstance(hold, MoveController):
            raise StateError(f"streaming starts from holding; the console is {state}")
        pose = hold.path.pose
        new_tau = tau if tau is not None else motion_tau(ctx, pose, pose)
        law = build_controller(controller, ctx.cfg, ctx.dt, gain=gain, tau=new_tau,
                               model=ctx.link_model)  # before any change
        if not isinstance(feedforward, bool):
            raise ValueError(f"feedforward must be true or false, got {feedforward!r}")
        self.begin_session("stream", latest, sink)
        hold.path.feedforward = feedforward
        self.switch(StreamController(ctx, hold.path, law, new_tau, source, cycle), cycle)
        ctx.sm.fire(Event.STREAM_START)
        log.info("streaming (%s, gain %s V/cm, tau %s s)", controller, law.gain, law.tau)

    def stop_stream(self, cycle: int) -> None:
        """streaming → holding where the platform is, with the holding law's own parameters."""
        ctx = self.ctx
        stream = self.streaming("no stream to stop")
        pose = stream.path.pose
        tau = motion_tau(ctx, pose, pose)
        law = motion_law(ctx, tau)   # before any change
        stream.path.retarget(pose)
        self.switch(MoveController(ctx, stream.path, law, tau, "holding"), cycle)
        ctx.sm.fire(Event.STREAM_STOP)

    def streaming(self, refusal: str = "not streaming") -> StreamController:
        """The stream controller; StateError when not streaming."""
        stream, state = self.active, self.latch.state
        if state != "streaming" or not isinstance(stream, StreamController):
            raise StateError(f"{refusal}; the console is {state}")
        return stream

    def clear(self, cycle: int, recorder) -> None:
        """A reset (lock held, the halt latched): a run still open ends halted, nothing stays
        pending or active, the session (if any) ends."""
        if self.run is not None:
            recorder.announce(recorder.end_run(self.run, "halted", cycle))
        self.pending = None
        self.end_session(recorder.latest, recorder.owner.record_sink)
        self.switch(None, cycle)
