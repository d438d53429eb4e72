"""The controller interface of the loop, its cycle input and command, and what controllers share:
the context (configuration, geometry, the state machine, the estimator), the valve law with its
saturation, and the computed-force law of a mode with its default τ of (49)."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ...config import Config
from ...control.laws import Controller, build_controller
from ...errors import LoadMarginFault
from ...control.estimator import PoseEstimator
from ...model.geometry import Geometry
from ...planning.generator import Envelope
from ..scheduler import Timing
from ..states import StateMachine
from ...model.statics import Payload, StaticsModel, balanced_payload, static_forces
from ...control.gains import calibrated_feedforward_voltage, calibrated_tau, feedforward_voltage, tau_from_k_star

__all__ = ["CycleInput", "Command", "ControllerContext", "LoopController", "valves", "rest", "default_tau_at",
           "motion_law", "motion_tau", "run_law"]


@dataclass(slots=True)
class CycleInput:
    """What a controller sees in one cycle: its number, ξ (cm), the static forces f (kgf) and the
    cycle's warnings (a controller appends to them). The loop refills one object every cycle: a
    controller reads it during ``update`` and keeps none of it."""

    cycle: int
    xi: np.ndarray
    f: np.ndarray
    warnings: list


@dataclass(slots=True)
class Command:
    """A controller's output for one cycle: reference r (cm), gains k (V/cm), valves u (V), the
    reference pose (cm, rad) or None, trajectory time t (s); ``fault`` halts the loop with that
    reason; ``finished`` hands the slot back (no controller active); ``successor`` takes over;
    ``u_cmd`` the valve command before saturation, V (None: the same as u)."""

    r: np.ndarray
    k: np.ndarray
    u: np.ndarray
    pose_cmd: np.ndarray | None = None
    t: float = 0.0
    fault: str | None = None
    finished: bool = False
    successor: "LoopController | None" = None
    u_cmd: np.ndarray | None = None


def rest(r: np.ndarray | None = None, pose_cmd: np.ndarray | None = None, t: float = 0.0, **kw) -> Command:
    """Valves zero (and gains zero), with the reference shown as given."""
    return Command(np.zeros(6) if r is None else r, np.zeros(6), np.zeros(6), pose_cmd, t, **kw)


@dataclass
class ControllerContext:
    """What every controller reads: the loop's configuration, geometry, period, state machine (the
    only place states change), estimator and timing, the payload and envelope in force, and the
    loop's recent warnings (cycle, text), and the active calibration's link model (None:
    nominal, docs/SPEC.md section 12b) with its id."""

    cfg: Config
    geom: Geometry
    dt: float
    sm: StateMachine
    estimator: PoseEstimator
    timing: Timing
    payload: Payload
    envelope: object
    notes: deque = field(default_factory=lambda: deque(maxlen=32))
    link_model: object = None
    calibration_id: str | None = None
    #: The time a streamed target's arrival and a cycle's "now" are read on (s): time.monotonic
    #: while the loop runs on its real-time schedule, the cycles' own time when it is stepped.
    clock: object = None

    def __post_init__(self):
        self.retracted = self.cfg.links.retracted_length_cm
        self.u_max = self.cfg.actuator.u_max_v

    def use_payload(self, payload: Payload, cond_halt: float) -> StaticsModel:
        """The payload in force: its statics model (returned) and an envelope on it under ``cond_halt``."""
        statics = StaticsModel.build(self.cfg, self.geom, payload)
        self.envelope = Envelope(self.cfg, self.geom, statics, self.dt, self.cfg.envelope_cond_limit(cond_halt))
        self.payload = payload
        return statics


class LoopController:
    """One controller of the loop. ``kind`` names it in telemetry ("run", "park", "move", "stream")."""

    kind = ""

    def on_activate(self, cycle: int) -> None:
        """Called once when the loop makes this the active controller (lock held)."""

    def on_deactivate(self) -> None:
        """Called once when another controller (or none) takes over (lock held)."""

    def update(self, inp: CycleInput) -> Command:
        raise NotImplementedError

    def status(self) -> dict | None:
        """The controller's part of the telemetry (``ControlLoop.motion_status``), or None."""
        return None


def valves(ctx: ControllerContext, law: Controller, e: np.ndarray, f: np.ndarray, warnings: list,
           rdot: np.ndarray | None = None):
    """Gains k (V/cm), valves u = k·e (V) saturated at ±u_max, whether it saturated, a fault and
    the command before saturation (V, the same array as u when it did not saturate):
    (None, None, False, reason, None) after a load-margin fault.

    ``rdot`` (cm/s, None: no feedforward): the reference's link speeds fed forward
    (docs/SPEC.md section 21): with a law that has a τ (computed force) u = k·(e + τ·ṙ), the
    gains of (46) taken for the direction of e + τ·ṙ; with the constant gain u = k·e + v(ṙ),
    v the valve voltage of :func:`~control_core.control.gains.feedforward_voltage` (with a
    calibration active: the calibrated valve's, friction included). The law's ``output`` then
    compensates the valves' offset and deadband where it does so (section 12b)."""
    try:
        if rdot is None:
            k = law.gains(f, e)
            u = k * e
        elif law.tau is not None:
            e = e + law.tau * rdot
            k = law.gains(f, e)
            u = k * e
        else:
            k = law.gains(f, e)
            ff = (feedforward_voltage(f, rdot, ctx.cfg.actuator) if ctx.link_model is None
                  else calibrated_feedforward_voltage(f, rdot, ctx.link_model))
            u = k * e + ff
        u = law.output(u)
    except LoadMarginFault as exc:
        return None, None, False, f"load margin fault: {exc}", None
    u_max = ctx.u_max
    ul = u.tolist()
    if max(ul) > u_max or min(ul) < -u_max:
        # The amplifier's input range is a physical limit: the command is saturated there,
        # and the operator is told (a warning each cycle it happens).
        sat = np.abs(u) > u_max
        warnings.append("valve saturated on link(s) " + ",".join(str(i + 1) for i in np.flatnonzero(sat)))
        return k, np.clip(u, -u_max, u_max), True, None, u
    return k, u, False, None, u


def default_tau_at(cfg: Config, geom: Geometry, z_mid: float, payload: Payload, link_model=None) -> float:
    """τ of eq. (49) from k* and f* at [0, 0, z_mid, 0, 0, 0] with the payload's weight at O_P, s;
    with a calibration's link model, the largest τ_i of its links (docs/SPEC.md section 12b)."""
    model = StaticsModel.build(cfg, geom, balanced_payload(payload.weight) if payload.weight > 0 else Payload())
    f_star = static_forces(model, np.array([0.0, 0.0, z_mid, 0.0, 0.0, 0.0])).f_p
    if link_model is not None:
        return calibrated_tau(cfg.control.k_star, f_star, link_model)
    return tau_from_k_star(cfg.control.k_star, float(f_star[0]), cfg.actuator)


def run_law(ctx: ControllerContext, spec) -> Controller:
    """The law of a run (a RunSpec): its controller and parameter checked as every controller's,
    τ's default (49) at the middle z of its trajectory, with the calibration in force; ValueError
    when the run was asked for under another calibration than the one in force."""
    if spec.calibration_id != ctx.calibration_id:
        raise ValueError(f"the run was asked for with calibration {spec.calibration_id!r}, but "
                         f"{ctx.calibration_id!r} is in force (null: nominal)")
    z = spec.trajectory.poses[:, 2]
    return build_controller(spec.controller, ctx.cfg, ctx.dt, gain=spec.gain, tau=spec.tau, model=ctx.link_model,
                            default_tau=lambda: default_tau_at(ctx.cfg, ctx.geom, 0.5 * (float(z.min()) + float(z.max())),
                                                               ctx.payload, ctx.link_model))


def motion_tau(ctx: ControllerContext, start: np.ndarray, target: np.ndarray) -> float:
    """τ of (49) for a motion from ``start`` to ``target``: at their middle z, with the payload in force, s."""
    return default_tau_at(ctx.cfg, ctx.geom, 0.5 * (float(start[2]) + float(target[2])), ctx.payload,
                          ctx.link_model)


def motion_law(ctx: ControllerContext, tau: float) -> Controller:
    """The computed-force law of a mode (park, engage, move, hold), checked against
    ``[limits.controller]`` like every controller; calibrated when a calibration is active."""
    return build_controller("computed_force", ctx.cfg, ctx.dt, tau=tau, model=ctx.link_model)
