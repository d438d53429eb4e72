"""What the loop hands out: a run request, the record of one cycle, the loop's plain status.

The API's shapes (the telemetry frame) are built from these at the server's edge.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.pose import POSE_FIELDS, POSE_UNITS, pose_from_dict, pose_to_dict
from .metrics import POSE_NAMES, RunEnd
from ..model.statics import Payload

__all__ = ["RunSpec", "CycleRecord", "LoopStatus", "LOG_COLUMNS", "LOG_UNITS", "log_column", "POSE_NAMES",
           "pose_to_dict", "pose_from_dict"]


#: The per-link quantities of a log row and the unit suffix of their columns.
_PER_LINK: tuple[tuple[str, str], ...] = (
    ("r", "cm"), ("xi", "cm"), ("u_cmd", "V"), ("u", "V"), ("k", "V_per_cm"), ("f", "kgf"),
    ("push_margin", "kgf"), ("pull_margin", "kgf"))
_PLAIN = ("cycle", "state", "cond", "calibration")
_SUFFIX: dict[str, str] = {"t": "s", **dict(_PER_LINK), **POSE_UNITS}


def log_column(name: str, link: int | None = None) -> str:
    """The log.csv column of a quantity, named with its unit: ``log_column("u", 1)`` → "u1_V",
    ``log_column("t")`` → "t_s", ``log_column("alpha")`` → "alpha_deg", ``log_column("cond")`` →
    "cond". KeyError for an unknown quantity or a per-link one without its link (1-6)."""
    if name in _PLAIN and link is None:
        return name
    per_link = name in dict(_PER_LINK)
    if name not in _SUFFIX or per_link != (link is not None) or (per_link and link not in range(1, 7)):
        raise KeyError(f"no log.csv column for {name!r}" + (f" link {link!r}" if link is not None else ""))
    return f"{name}{link if per_link else ''}_{_SUFFIX[name]}"


#: The columns of a run's (and a session's) log.csv, each named with its unit (docs/API.md log.csv):
#: trajectory time, cycle number, state; per link the reference, the length, the valve command before
#: and after saturation, the gain, the static force and the push and pull load margins; the pose
#: estimated on-line (cm, deg), cond(D) (dimensionless) and the calibration in force (its id or empty).
LOG_COLUMNS: tuple[str, ...] = (
    (log_column("t"), "cycle", "state")
    + tuple(log_column(q, i) for q, _ in _PER_LINK for i in range(1, 7))
    + tuple(log_column(p) for p in POSE_FIELDS) + ("cond", "calibration"))

#: The unit of each column of LOG_COLUMNS as text ("" for a dimensionless or text column).
LOG_UNITS: dict[str, str] = {c: "" if c in _PLAIN else c.rsplit("_", 1)[1].replace("V_per_cm", "V/cm")
                             for c in LOG_COLUMNS}
LOG_UNITS.update({log_column("k", i): "V/cm" for i in range(1, 7)})


@dataclass(frozen=True)
class RunSpec:
    """A run request: trajectory, controller and its parameter.

    controller : a name of control_core.control.laws.CONTROLLERS: "constant" (u = gain·e, gain in
    V/cm) or "computed_force" (eq. (46) with τ in s; None → the default τ of eq. (49)).
    feedforward : the reference's link speeds fed forward (docs/SPEC.md section 21); False is the
    paper's law u = k·e.
    calibration_id : the calibration in force when the run was asked for (None: nominal); the
    loop refuses the run when another one is in force by then; every log row of the run names it.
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
        if self.calibration_id is not None and (not isinstance(self.calibration_id, str) or not self.calibration_id):
            raise ValueError(f"calibration_id must be a non-empty text or null, got {self.calibration_id!r}")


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
    u_cmd: np.ndarray | None = None
    calibration: str | None = None

    @property
    def row(self) -> tuple:
        """The log.csv row in LOG_COLUMNS order (pose angles in degrees)."""
        p = self.pose.tolist()
        u = self.u.tolist()
        u_cmd = u if self.u_cmd is None else self.u_cmd.tolist()
        m = np.asarray(self.margins, dtype=float)
        return ((round(self.t, 6), self.cycle, self.state) + tuple(self.r.tolist()) + tuple(self.xi.tolist())
                + tuple(u_cmd) + tuple(u) + tuple(self.k.tolist()) + tuple(self.f.tolist())
                + tuple(m[:, 0].tolist()) + tuple(m[:, 1].tolist())
                + (p[0], p[1], p[2], math.degrees(p[3]), math.degrees(p[4]), math.degrees(p[5]), self.cond,
                   self.calibration or ""))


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
