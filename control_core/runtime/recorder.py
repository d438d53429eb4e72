"""The cycle's record: the run's metrics and, on a run's last cycle, its end (stored and
announced to ``on_run_end``), the mode session's id and end, and the hand-over to ``record_sink``
(every record of a run or a session). Also the record of a cycle that raised (valves zero)."""
from __future__ import annotations

import logging
import math

import numpy as np

from .records import CycleRecord, LoopStatus
from .metrics import RunEnd
from .scheduler import Timing
from .controllers import Command, RunController
from .controllers.base import rest
from .latch import HaltLatch
from .pipeline import log_throttled
from .slot import ControllerSlot

__all__ = ["Recorder"]

log = logging.getLogger("control_core.runtime.loop")


class Recorder:
    """Builds and hands out the records of one loop. ``owner`` carries the callbacks the loop's
    users set (``record_sink``, ``on_run_end``), read at each use."""

    def __init__(self, owner, slot: ControllerSlot, latch: HaltLatch, timing: Timing, dt: float):
        self.owner, self.slot, self.latch, self.timing, self.dt = owner, slot, latch, timing, dt
        self.latest: CycleRecord | None = None

    def record(self, cycle: int, xi, f, cond: float, margins, cmd: Command, warnings: list,
               failed: bool = False) -> CycleRecord:
        """The cycle's record, the run's metrics and, on its last cycle, the run's end (lock held).
        ``failed``: the record of a cycle that raised (valves zero; the sink's failure only logged)."""
        slot = self.slot
        ctx = slot.ctx
        run, state = slot.run, ctx.sm.state
        pose = ctx.estimator.pose.copy()
        cond = cond if math.isfinite(cond) else 0.0
        notes = ctx.notes
        for w in warnings:
            notes.append((cycle, w))
        if run is not None and state == "running" and cmd.pose_cmd is not None and not failed:
            run.metrics.add_running(pose, cmd.pose_cmd, cmd.r, xi, cond, len(warnings))
        run_end = self.end_run(run, state, cycle) if run is not None and state in ("done", "halted") else None
        session, session_end = slot.stamp(state)
        # A record names its run; between runs, the last one (so a frame never pairs a new
        # run's id with the previous run's state).
        rec = CycleRecord(run_id=run.run_id if run is not None else slot.last_run_id, cycle=cycle,
                          t=run.time(cycle) if failed and run is not None else cmd.t, state=state, r=cmd.r, xi=xi,
                          u=cmd.u, k=cmd.k, f=f, pose=pose, cond=cond, margins=margins, pose_cmd=cmd.pose_cmd,
                          warnings=tuple(warnings), halt_reason=self.latch.reason, run_end=run_end,
                          session=session, session_end=session_end, u_cmd=cmd.u_cmd,
                          calibration=run.spec.calibration_id if run is not None else None)
        sink = self.owner.record_sink
        if (run is not None or session is not None) and sink is not None:
            try:
                sink(rec)
            except Exception:
                if not failed:
                    raise
                log.exception("record sink failed for the halt cycle")
        self.latest = rec
        if run_end is not None:
            self.announce(run_end)
        return rec

    def cycle_failed(self, exc: BaseException, cycle: int, driver, throttle) -> None:
        """An exception escaped a cycle (lock held): halt once with its cause named, close the
        valves, record the halt cycle (valves zero; it ends the run under way). Repeats (a cycle
        that keeps failing while halted) only close the valves again; the log gets one traceback,
        then a summary now and then."""
        cause, where = fault_cause(exc)
        log_throttled(throttle, ("cycle", type(exc).__name__, where), logging.ERROR,
                      "control cycle failed (%s); halting", cause, exc_info=True)
        try:
            driver.safe()
        except Exception as safe_exc:
            log_throttled(throttle, ("safe", type(safe_exc).__name__), logging.ERROR,
                          "driver.safe() failed after a failed cycle: %s", safe_exc)
        latch = self.latch
        if latch.sm.state != "halted":
            reason = latch.request or f"internal error in the control cycle ({cause}); valves closed; reset to continue"
            log.warning("halt: %s", reason)
            latch.latch(reason)
            latch.request = None
            xi = self.latest.xi.copy() if self.latest is not None else np.zeros(6)
            self.record(cycle, xi, np.zeros(6), 0.0, np.zeros((6, 2)), rest(), [], failed=True)
        latch.request = None

    def status(self, run_id: str | None, timing: dict, cond_halt: float, motion: dict | None) -> LoopStatus:
        """The loop's plain status for a telemetry frame: the latest record, the distinct warnings
        of the last second, the timing's period, jitter p99 and overruns."""
        rec, ctx = self.latest, self.slot.ctx
        now, horizon = (rec.cycle if rec else 0), int(round(1.0 / self.dt))
        warnings = tuple(sorted({w for c, w in list(ctx.notes) if now - c <= horizon}))
        return LoopStatus(record=rec, state=ctx.sm.state, halt_reason=self.latch.reason, run_id=run_id,
                          pose=ctx.estimator.pose.copy(), warnings=warnings,
                          loop={k: timing[k] for k in ("period_ms", "jitter_ms_p99", "overruns")},
                          payload=ctx.payload, cond_halt=cond_halt, motion=motion)

    def end_run(self, run: RunController, status: str, cycle: int) -> RunEnd:
        """Close the run under way: its metrics stored, the slot emptied; the run's end (lock held)."""
        end = run.end(status, cycle, self.latch.reason, self.timing.summary(self.dt)["period_ms"])
        self.slot.metrics[run.run_id] = end.metrics
        self.slot.switch(None, cycle)
        return end

    def announce(self, end: RunEnd) -> None:
        callback = self.owner.on_run_end
        if callback is not None:
            try:
                callback(end.run_id, end.status, end.metrics)
            except Exception:
                log.exception("on_run_end callback failed")


def fault_cause(exc: BaseException) -> tuple[str, tuple | None]:
    """An exception's cause as one line (at most 300 characters) and where it was raised."""
    cause = f"{type(exc).__name__}: {exc}"
    if len(cause) > 300:
        cause = cause[:297] + "..."
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return cause, ((tb.tb_frame.f_code.co_filename, tb.tb_lineno) if tb is not None else None)
