"""A run's metrics (docs/API.md ``metrics`` of a run) accumulated cycle by cycle, and the run's end event.

Tracking figures are taken over the running phase only: the largest spread of the six link
extensions, the largest absolute pose error per axis (cm, degrees), the largest link error, the
largest cond(D), and the counts of cycles, saturated cycles and warnings. The loop's health is
counted over the whole run: frames lost, stalls, the largest lateness.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.pose import POSE_FIELDS

__all__ = ["RunMetrics", "RunEnd", "POSE_NAMES", "LOOP_FIELDS"]

POSE_NAMES = POSE_FIELDS  # control_core.model.pose
#: The loop-timing fields of a run's metrics (over the run's cycles).
_DEG = 180.0 / math.pi
LOOP_FIELDS = ("period_ms", "jitter_ms_p50", "jitter_ms_p99", "jitter_ms_max", "overruns", "stalls")


@dataclass(frozen=True)
class RunEnd:
    """The end of a run, carried by its terminal cycle record: status ("done" | "halted"), the
    halt reason, and the run's metrics."""

    run_id: str
    status: str
    metrics: dict
    halt_reason: str | None = None


class RunMetrics:
    """The accumulators of one run."""

    def __init__(self, overruns_at_start: int = 0):
        self.spread_max = 0.0
        self.max_abs_error = [0.0] * 6       # cm, cm, cm, deg, deg, deg
        self.max_link_error = 0.0
        self.cond_max = 0.0
        self.saturated_cycles = 0
        self.warnings = 0
        self.cycles_running = 0
        self.frames_lost = 0
        self.stalls = 0
        self.overruns_at_start = overruns_at_start
        self.late_max = 0.0

    def add_running(self, pose: np.ndarray, pose_cmd: np.ndarray, r: np.ndarray, xi: np.ndarray, cond: float,
                    n_warnings: int) -> None:
        """One cycle of the running phase (pose and reference in cm/rad, r and ξ in cm)."""
        self.cycles_running += 1
        xs = xi.tolist()
        spread = max(xs) - min(xs)
        if spread > self.spread_max:
            self.spread_max = spread
        acc = self.max_abs_error
        p, q = pose.tolist(), pose_cmd.tolist()
        for i in range(6):
            e = abs(p[i] - q[i]) if i < 3 else abs(p[i] - q[i]) * _DEG
            if e > acc[i]:
                acc[i] = e
        rs = r.tolist()
        link = max([abs(rs[i] - xs[i]) for i in range(6)])
        if link > self.max_link_error:
            self.max_link_error = link
        if cond > self.cond_max:
            self.cond_max = cond
        self.warnings += n_warnings

    def note_lateness(self, late: float) -> None:
        if late > self.late_max:
            self.late_max = late

    def result(self, status: str, halt_reason: str | None, params: dict, orientation_source: str, cycles: int,
               loop: dict) -> dict:
        """The metrics document. params: controller, gain (constant only), tau. loop: the timing
        over the run's cycles (:data:`LOOP_FIELDS`)."""
        return {
            "status": status,
            "halt_reason": halt_reason if status == "halted" else None,
            "controller": params["controller"],
            "gain": params["gain"],
            "tau": params["tau"],
            "orientation_source": orientation_source,
            "spread_max_cm": self.spread_max,
            "max_abs_error": dict(zip(POSE_NAMES, self.max_abs_error)),
            "max_link_error_cm": self.max_link_error,
            "cond_max": self.cond_max,
            "cycles_running": self.cycles_running,
            "saturated_cycles": self.saturated_cycles,
            "warnings": self.warnings,
            "frames_lost": self.frames_lost,
            "cycles": cycles,
            # over this run's cycles (p50/p99 over its last minute at most; max and counts exact)
            "loop": {k: loop[k] for k in LOOP_FIELDS},
        }
