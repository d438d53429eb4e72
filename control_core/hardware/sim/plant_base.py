"""The common part of the simulated plants (:class:`Plant`): state, link range and end stops,
the forces of the current pose, the integration of one step (docs/SPEC.md section 9).

Integration (both plants)
-------------------------
The valve voltage u is held over a step (zero-order hold, one control period). Inside a step the
link speeds are integrated on a fixed internal grid of ``plant.internal_step_s`` with composite
Simpson quadrature (nodes every half internal step). Because the oil is incompressible, ξ̇ is an
algebraic function of the spool input and the link force, so along the grid only the force and
the spool vary: the force is taken as its value at the start of the step plus the linear trend
of the previous step (the forces change by hundredths of a kgf per control period in the paper's
experiments; against an RK4 reference that re-evaluates them, ξ agrees to 2e-6 relative); the
spool follows its first-order lag in closed form. The pose at the end of the step is solved from
the new lengths by forward kinematics (eq. (7), chord/Newton iterations) warm-started with the
prediction q + J⁻¹Δξ plus the previous step's second-order remainder, which usually meets the
tolerance at once, so the pose and ξ are consistent to FK_TOL_CM (1e-6 cm); the forces are then
recomputed exactly at the new pose.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from ...config import Config
from ...errors import NonFiniteInput
from ...model.geometry import Geometry
from ...model.hydraulics import load_margins
from ...model.kinematics import check_lengths
from .rigid_body import MassModel, PlantKinematics
from ...model.statics import Payload

__all__ = ["Plant", "DEFAULT_INITIAL_POSE", "NONE_STALLED"]

DEFAULT_INITIAL_POSE = np.array([0.0, 0.0, 65.0, 0.0, 0.0, 0.0])

NONE_STALLED = np.zeros(6, dtype=bool)
NONE_STALLED.setflags(write=False)


def _simpson_weights(n: int, dt: float) -> np.ndarray:
    """Composite Simpson weights on 2n+1 nodes spaced dt/(2n): shape (2n+1,), s."""
    w = np.full(2 * n + 1, 2.0)
    w[1::2] = 4.0
    w[0] = w[-1] = 1.0
    return w * (dt / n / 6.0)


class Plant(ABC):
    """A simulated platform. Drive it with ``step(u, dt)``; read it with ``sensors()``.

    Common attributes (read-only properties): ``time`` s; ``pose`` (6,) cm/rad; ``xi`` (6,) cm
    (ξ_i = l_i − retracted length); ``xi_dot`` (6,) cm/s at the end of the last step;
    ``static_forces`` (6,) kgf, the static f_P_ix of the current pose (eq. (31), negative in
    compression); ``dynamic_forces`` (6,) kgf, the true axial link forces (== static for the
    ideal plant); ``stalled`` (6,) bool, a link that cannot move in the direction it is driven
    (load margin <= 0); ``kind``.
    """

    kind: str = ""

    def __init__(self, cfg: Config, payload: Payload | None, initial_pose: np.ndarray | None):
        self.cfg = cfg
        self.geom = Geometry.from_config(cfg)
        self._kin = PlantKinematics(self.geom)
        act = cfg.actuator
        self._pa1 = act.push_capacity
        self._pa2 = act.pull_capacity
        self._l0 = cfg.links.retracted_length_cm
        lk = cfg.links
        self._xi_min = lk.min_length_cm - lk.length_tolerance_cm - self._l0
        self._xi_max = lk.max_length_cm + lk.length_tolerance_cm - self._l0
        q0 = DEFAULT_INITIAL_POSE if initial_pose is None else np.asarray(initial_pose, dtype=float)
        if q0.shape != (6,) or not np.all(np.isfinite(q0)):
            raise NonFiniteInput(f"initial pose must be 6 finite numbers [x, y, z, alpha, beta, gamma] "
                                 f"(cm, rad), got {initial_pose!r}")
        fr = self._kin.frame(q0.copy())
        check_lengths(fr.l, cfg.links)
        self._frame = fr
        self._xi = fr.l - self._l0
        self._xi_dot = np.zeros(6)
        self._twist = np.zeros(6)
        self._time = 0.0
        self._stalled = np.zeros(6, dtype=bool)
        self._at_end_stop = np.zeros(6, dtype=bool)
        self._near_stop = False
        self._any_end_stop = False
        self._fk_curvature = np.zeros(6)
        self._fk_dd = 0.0
        self._grid_cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._last_dt = 0.0
        self._set_mass(Payload() if payload is None else payload)

    # -- common machinery ---------------------------------------------------------------------

    def _set_mass(self, payload: Payload) -> None:
        if not isinstance(payload, Payload):
            raise TypeError(f"payload must be a statics.Payload, got {type(payload).__name__}")
        self._mass = MassModel(self.cfg, payload)
        self._refresh_forces(reset_trend=True)

    @abstractmethod
    def _refresh_forces(self, reset_trend: bool) -> None:
        """Recompute the forces at the current frame (after a move or a payload change)."""

    def _nodes(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The internal grid of a step of dt s: nodes every half internal step.

        Returns (t (2n+1,) s, t/dt as a column (2n+1, 1), Simpson weights (2n+1,) s), cached.
        """
        grid = self._grid_cache.get(dt)
        if grid is None:
            n = max(1, math.ceil(dt / self.cfg.plant.internal_step_s - 1e-9))
            t = np.linspace(0.0, dt, 2 * n + 1)
            if len(self._grid_cache) > 16:
                self._grid_cache.clear()
            grid = self._grid_cache[dt] = (t, (t / dt)[:, None], _simpson_weights(n, dt))
        return grid

    @staticmethod
    def _check_step(u: np.ndarray, dt: float) -> np.ndarray:
        """u as a fresh float array (6,) V; ValueError (NonFiniteInput for NaN/inf) otherwise."""
        u = np.array(u, dtype=float)
        if u.shape != (6,):
            raise ValueError(f"valve voltages u must have shape (6,) V, got shape {u.shape}")
        if not math.isfinite(u.sum()):
            bad = ~np.isfinite(u)
            if bad.any():
                i = int(np.argmax(bad))
                raise NonFiniteInput(f"valve voltage u{i + 1} is not finite ({u[i]} V); nothing integrated")
        if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"plant step dt must be a finite time > 0 s, got {dt!r}")
        return u

    def _move_to(self, xi_new: np.ndarray) -> None:
        """Clamp to the stroke, solve the new pose by FK (warm-started), store ξ and the frame."""
        lo, hi = xi_new.min(), xi_new.max()
        self._near_stop = lo <= self._xi_min or hi >= self._xi_max
        if lo < self._xi_min or hi > self._xi_max:
            xi_new = np.clip(xi_new, self._xi_min, self._xi_max)
        fr = self._frame
        d = xi_new - self._xi
        first = fr.q + fr.euler_step(d)                       # first-order prediction
        # The second-order remainder changes little from one step to the next: reuse the last
        # one, scaled with |Δξ|², so that the prediction usually meets FK_TOL_CM at once.
        dd = d @ d
        ratio = dd / self._fk_dd if self._fk_dd > 0 else 0.0
        guess = first + self._fk_curvature * ratio if ratio < 4.0 else first
        self._frame = new = self._kin.solve(xi_new + self._l0, guess, fr)
        # The remainder that would have been exact: what was added, minus the residual's share.
        self._fk_curvature = (new.q - first) - new.euler_step(new.residual)
        self._fk_dd = dd
        self._xi = xi_new

    def _end_stops(self, speed: np.ndarray) -> np.ndarray:
        """Zero the speed of links pressed against an end of their stroke; flag them."""
        if not self._near_stop:
            if self._any_end_stop:
                self._at_end_stop = np.zeros(6, dtype=bool)
                self._any_end_stop = False
            return speed
        self._any_end_stop = True
        self._at_end_stop = (((self._xi <= self._xi_min) & (speed < 0))
                             | ((self._xi >= self._xi_max) & (speed > 0)))
        return np.where(self._at_end_stop, 0.0, speed)

    def step(self, u: np.ndarray, dt: float) -> None:
        """Advance by dt s with valve voltages u (6,) V held (zero-order hold).

        Raises ValueError (NonFiniteInput for NaN/inf) before anything is integrated.
        """
        self._advance(self._check_step(u, dt), dt)

    @abstractmethod
    def _advance(self, u: np.ndarray, dt: float) -> None:
        """step() after validation: u a float array (6,) of finite V, dt a finite time > 0 s."""

    @abstractmethod
    def sensors(self) -> tuple[np.ndarray, np.ndarray]:
        """The sample taken at the end of the last step: (lvdt_v (6,) V, gyro_v (3,) V)."""

    def set_payload(self, payload: Payload) -> None:
        """Change the plant's payload (point masses in {P}); takes effect from the next step."""
        self._set_mass(payload)

    def is_finite(self) -> bool:
        """True when the whole state (pose, ξ, speeds, forces, time, sensor sample) is finite."""
        parts = (self._frame.q, self._xi, self._xi_dot, self._twist, self._f_static, self.dynamic_forces,
                 *self.sensors())
        return math.isfinite(self._time) and all(np.all(np.isfinite(p)) for p in parts)

    def reset_at_rest(self, pose: np.ndarray | None = None) -> None:
        """Put the plant at rest at `pose` (6,) cm/rad (default: DEFAULT_INITIAL_POSE): speeds,
        valves and force trends zero, forces recomputed, sensors sampled again; the payload,
        the per-link parameters and (when finite) the time are kept. For a simulated plant
        whose state stopped being finite (a reset after an internal error).

        Raises NonFiniteInput for a non-finite pose, LinkLengthError for one outside the link range.
        """
        q = DEFAULT_INITIAL_POSE.copy() if pose is None else np.array(pose, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise NonFiniteInput(f"rest pose must be 6 finite numbers [x, y, z, alpha, beta, gamma] "
                                 f"(cm, rad), got {pose!r}")
        fr = self._kin.frame(q)
        check_lengths(fr.l, self.cfg.links)
        self._frame = fr
        self._xi = fr.l - self._l0
        self._xi_dot = np.zeros(6)
        self._twist = np.zeros(6)
        if not math.isfinite(self._time):
            self._time = 0.0
        self._stalled = np.zeros(6, dtype=bool)
        self._at_end_stop = np.zeros(6, dtype=bool)
        self._near_stop = False
        self._any_end_stop = False
        self._fk_curvature = np.zeros(6)
        self._fk_dd = 0.0
        self._last_dt = 0.0
        self._rest()
        self._refresh_forces(reset_trend=True)
        self._resample()

    @abstractmethod
    def _rest(self) -> None:
        """reset_at_rest(): zero the subclass's own dynamic state (valves, spools, trends)."""

    @abstractmethod
    def _resample(self) -> None:
        """reset_at_rest(): sample the sensors again at the current state."""

    @property
    def payload(self) -> Payload:
        return self._mass.payload

    @property
    def time(self) -> float:
        """Plant time, s (0 at construction)."""
        return self._time

    @property
    def pose(self) -> np.ndarray:
        """True pose [x, y, z, α, β, γ], cm and rad, shape (6,)."""
        return self._frame.q.copy()

    @property
    def lengths(self) -> np.ndarray:
        """True link lengths l_i, cm, shape (6,)."""
        return self._frame.l.copy()

    @property
    def xi(self) -> np.ndarray:
        """True piston displacements ξ_i = l_i − retracted length, cm, shape (6,)."""
        return self._xi.copy()

    @property
    def xi_dot(self) -> np.ndarray:
        """Link speeds ξ̇_i at the end of the last step, cm/s, shape (6,)."""
        return self._xi_dot.copy()

    @property
    def body_rates(self) -> np.ndarray:
        """True body rates [P, Q, R] (roll, pitch, yaw about the axes of {P}), rad/s, shape (3,)."""
        return self._frame.R.T @ self._twist[3:]

    @property
    def static_forces(self) -> np.ndarray:
        """Static f_P_ix of the current pose with the plant's payload, eq. (31), kgf, shape (6,)."""
        return self._f_static.copy()

    @property
    @abstractmethod
    def dynamic_forces(self) -> np.ndarray:
        """True axial link forces f_P_ix, kgf, shape (6,)."""

    @property
    def stalled(self) -> np.ndarray:
        """Links driven (u ≠ 0) whose load margin in that direction is <= 0: they do not move."""
        return self._stalled.copy()

    @property
    def at_end_stop(self) -> np.ndarray:
        """Links held at an end of their stroke (the link length range ± its tolerance)."""
        return self._at_end_stop.copy()

    @property
    def load_margins(self) -> tuple[np.ndarray, np.ndarray]:
        """(p_s a_1 + f, p_s a_2 − f) of the true (dynamic) forces, kgf, shapes (6,)."""
        return load_margins(self.dynamic_forces, self.cfg.actuator)
