"""What the loop hands out: a run request, the record of one cycle, the loop's plain status.

The API's shapes (the telemetry frame) are built from these at the server's edge.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.pose import POSE_FIELDS, pose_from_dict, pose_to_dict
from .metrics import POSE_NAMES, RunEnd
from ..model.statics import Payload

__all__ = ["RunSpec", "CycleRecord", "LoopStatus", "LOG_COLUMNS", "POSE_NAMES", "pose_to_dict", "pose_from_dict"]

LOG_COLUMNS: tuple[str, ...] = (
    ("t", "state")
    + tuple(f"r{i}" for i in range(1, 7))
    + tuple(f"xi{i}" for i in range(1, 7))
    + tuple(f"u{i}" for i in range(1, 7))
    + tuple(f"k{i}" for i in range(1, 7))
    + tuple(f"f{i}" for i in range(1, 7))
    + POSE_FIELDS + ("cond",)
)


@dataclass(frozen=True)
class RunSpec:
    """A run request: trajectory, controller and its parameter.

    controller : a name of control_core.control.laws.CONTROLLERS: "constant" (u = gain·e, gain in
    V/cm) or "computed_force" (eq. (46) with τ in s; None → the default τ of eq. (49)).
    feedforward : the reference's link speeds fed forward (docs/SPEC.md section 21); False is the
    paper's law u = k·e.
    calibration_id : the calibration in force when the run was asked for (None: nominal); the
    loop refuses the run when another one is in force by then.
    """

    run_id: str
    trajectory: object
    controller: str = "computed_force"
    gain: float = 1.8
    tau: float | None = None
    feedforward: bool = False
    calibration_id: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.feedforward, bool):
            raise ValueError(f"feedforward must be true or false, got {self.feedforward!r}")


@dataclass(frozen=True, slots=True)
class CycleRecord:
    """One control cycle, as logged (docs/API.md log.csv) and shown live.

    t : trajectory time, s (negative before the running phase). r, xi : cm, shape (6,).
    u : V. k : V/cm. f : static f_P_ix, kgf. pose : estimated on-line, cm/rad. cond : cond(D).
    run_end : on a run's terminal record (done or halted) only: the run's end with its metrics.
    session : the mode session the cycle belongs to (park, engage, move, stream and the hold that
    follows; control_core.runtime.slot), None in a run or at rest. session_end : the session's
    last record.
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
    run_end: RunEnd | None = None
    session: str | None = None
    session_end: bool = False

    @property
    def row(self) -> tuple:
        """The log.csv row in LOG_COLUMNS order (pose angles in degrees)."""
        p = self.pose.tolist()
        return ((round(self.t, 6), self.state) + tuple(self.r.tolist()) + tuple(self.xi.tolist())
                + tuple(self.u.tolist()) + tuple(self.k.tolist()) + tuple(self.f.tolist())
                + (p[0], p[1], p[2], math.degrees(p[3]), math.degrees(p[4]), math.degrees(p[5]), self.cond))


@dataclass(frozen=True)
class LoopStatus:
    """The loop's state for a telemetry frame, as plain values (the server shapes the frame).

    record : the latest cycle (None before the first). state, halt_reason, run_id : the loop's
    (used when there is no record yet). pose : the current estimate, cm/rad. warnings : the
    distinct warnings of the last second. loop : period_ms, jitter_ms_p99, overruns. motion : the
    active mode (ControlLoop.motion_status) or None.
    """

    record: CycleRecord | None
    state: str
    halt_reason: str | None
    run_id: str | None
    pose: np.ndarray
    warnings: tuple[str, ...]
    loop: dict
    payload: Payload
    cond_halt: float
    motion: dict | None
