"""The simulated plant: an ideal and a realistic hydraulic Stewart platform (docs/SPEC.md sections 9, 12).

Two fidelities behind one interface (:class:`Plant`), chosen by :func:`make_plant`:

``ideal``
    Exactly the paper's model: link speeds from eq. (43)/(44) with the true static link forces
    f_P_ix of the current pose (eq. (31), the plant's own payload), perfect sensors
    (LVDT 0.2 V/cm · ξ_i, gyros the exact body rates (35) of the motion). State: ξ (6,) cm; the
    pose follows from ξ by forward kinematics.

``realistic`` (the default)
    Not the controller's model: the true link forces are *dynamic* (rigid-body platform and
    payload, links with their own inertia), the cylinders have Coulomb and viscous friction, the
    valves saturate at ±u_max_v and lag, each link's c_w and friction differ (seeded), the LVDTs
    are noisy and quantised, the gyros noisy, clipped and biased with a warm-up drift. Every
    parameter is in ``config/platform.toml`` [plant] and is an engineering assumption.

The rigid-body parts (the kinematics of a pose with its link-speed Jacobian, forward kinematics
fused for the inner loop, the mass model and its Newton-Euler link forces) are in
:mod:`control_core.rigid_body`; this module integrates them over time.

Units: cm, kgf, s, V, rad. Mass in kgf·s²/cm (a mass of m kg weighs m kgf; its mass is
m / g_c with g_c = 980.665 cm/s²).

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

Realistic dynamics (docs/SPEC.md section 12)
---------------------------------------
The incompressible hydraulics set the motion, the rigid bodies set the forces:

* link speeds from the orifice and continuity equations (38)-(41) with the load equation with
  friction, p_1 a_1 − p_2 a_2 = −f_P_ix + F_c + b|ξ̇| (push; mirrored for pull). With
  g = c_w |u_s| / sqrt(a_1³ + a_2³) this is the quadratic ξ̇²/g² + b ξ̇ = M − F_c in the speed,
  M the load margin of (43)/(44), solved in closed form :func:`_friction_speed`;
  M − F_c <= 0 is a stall (speed 0, flagged), never a NaN;
* the true link force f_P_ix is dynamic: Newton-Euler for platform + payload (mass, combined
  centre of mass, inertia of a uniform disc plus m r² of the point masses) and for each link (its
  weight w_i as a point mass at mid-link, rotating about B_i, so its transverse force on the
  platform is ½(w_i k_B + m_i a_Pi / 2)⊥). Link-space form f = f_base + W ξ̈ with
  W = −J⁻ᵀ M₆ J⁻¹ (M₆ the spatial mass matrix about O_P, J the link-speed Jacobian with
  respect to the twist) and f_base the static force plus the centripetal/gyroscopic terms;
* the link acceleration ξ̈ in the inertial term is that of the quasi-static link speed, driven by
  the moving valve spool: ξ̈ = ∂ξ̇/∂u_s · u̇_s (first-order singular perturbation). An explicit
  "previous step's acceleration" lag is unstable here: the link-speed time constant
  m ξ̇ / (2M) (1-3 ms) is longer than the internal step, so the lagged loop gain exceeds 1.
  Neglected: the delay of that fast link-speed mode itself (≈ 1-3 ms) and the axial inertia of
  the piston rods (as in the paper). With ``valve_lag_s = 0`` the impulse of a speed step is not
  represented;
* q̇ follows from ξ̇ through the inverse of the link Jacobian (the twist is J⁻¹ ξ̇), the pose
  from forward kinematics as above;
* the cylinders stop at the ends of their stroke (the link length range ± tolerance): speed 0,
  flagged in ``at_end_stop`` (the load carried by a stop is not modelled).
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from .config import Config
from .errors import NonFiniteInput
from .geometry import Geometry
from .hydraulics import load_margins
from .kinematics import check_lengths
from .orientation import rates_to_gyro_volts
from .rigid_body import GRAVITY_CM_S2, MassModel, PlantKinematics
from .statics import Payload

#: The fully retracted pose [x, y, z, α, β, γ] (cm, rad) where the paper's Experiment 1 starts.
DEFAULT_INITIAL_POSE = np.array([0.0, 0.0, 65.0, 0.0, 0.0, 0.0])

_NONE_STALLED = np.zeros(6, dtype=bool)
_NONE_STALLED.setflags(write=False)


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


class IdealPlant(Plant):
    """The paper's model exactly: ξ̇ from (43)/(44) with the true static forces, perfect sensors.

    No friction, no saturation, no valve lag, no noise; deterministic (no seed).
    """

    kind = "ideal"

    def __init__(self, cfg: Config, payload: Payload | None = None, initial_pose: np.ndarray | None = None):
        self._gain = cfg.actuator.c_w / cfg.actuator.area_factor   # c_w / sqrt(a_1³ + a_2³)
        self._lvdt_scale = cfg.sensors.lvdt_v_per_cm
        self._gyro_v_per_rad_s = float(rates_to_gyro_volts(1.0, cfg.sensors))   # Table 1 scaling
        self._f_static = np.zeros(6)
        self._trend = np.zeros(6)
        super().__init__(cfg, payload, initial_pose)
        self._u = np.zeros(6)
        self._sample()

    def _refresh_forces(self, reset_trend: bool) -> None:
        f = self._mass.static_forces(self._frame)
        self._trend = np.zeros(6) if reset_trend else f - self._f_static
        self._f_static = f

    def _advance(self, u: np.ndarray, dt: float) -> None:
        """Integrate (43)/(44) over dt s with u (6,) V held; see the module docstring.

        Along the internal grid the margin p_s a_1 + f (u >= 0) or p_s a_2 − f (u < 0) is the
        start-of-step margin plus the previous step's trend; a margin <= 0 gives speed 0.
        """
        _, frac, w = self._nodes(dt)
        push = u >= 0
        if push.all():
            c0, sgn = self._pa1, 1.0
        else:
            c0 = np.where(push, self._pa1, self._pa2)
            sgn = np.where(push, 1.0, -1.0)
        # The force trend is per step; rescale it when the step length changes.
        trend = self._trend * (dt / self._last_dt) if self._last_dt else self._trend
        margin = (c0 + sgn * self._f_static) + frac * (sgn * trend)
        root_integral = w @ np.sqrt(np.maximum(margin, 0.0))       # ∫ sqrt(margin) dt, (6,)
        f_before = self._f_static
        self._move_to(self._xi + self._gain * u * root_integral)
        self._u = u
        self._time += dt
        self._last_dt = dt
        f = self._mass.static_forces(self._frame)
        self._trend = f - f_before
        self._f_static = f
        margin_end = c0 + sgn * f
        if margin_end.min() > 0.0:
            self._stalled = _NONE_STALLED
            v_end = (self._gain * u) * np.sqrt(margin_end)
        else:
            self._stalled = (u != 0) & (margin_end <= 0)
            v_end = (self._gain * u) * np.sqrt(np.maximum(margin_end, 0.0))
        self._xi_dot = v_end = self._end_stops(v_end)
        self._twist = self._frame.Jinv @ v_end
        self._sample()

    def _sample(self) -> None:
        self._lvdt = self._lvdt_scale * self._xi
        self._gyro = (self._frame.R.T @ self._twist[3:]) * self._gyro_v_per_rad_s

    def _rest(self) -> None:
        self._u = np.zeros(6)
        self._trend = np.zeros(6)

    def _resample(self) -> None:
        self._sample()

    def sensors(self) -> tuple[np.ndarray, np.ndarray]:
        """Perfect sensors: LVDT = 0.2 V/cm · ξ (6,), gyro = exact body rates in V (3,), unclipped."""
        return self._lvdt.copy(), self._gyro.copy()

    def set_payload(self, payload: Payload) -> None:
        super().set_payload(payload)
        self._sample()

    @property
    def dynamic_forces(self) -> np.ndarray:
        """Equal to the static forces: the ideal plant has no dynamics."""
        return self._f_static.copy()


class RealisticPlant(Plant):
    """Rigid-body forces, friction, valve saturation and lag, per-link spread, sensor errors.

    Deterministic for a seed (numpy Generator): one stream draws the per-link parameters, an
    independent one the sensor noise, so the noise does not depend on how many parameters exist.
    """

    kind = "realistic"

    def __init__(self, cfg: Config, payload: Payload | None = None, initial_pose: np.ndarray | None = None,
                 seed: int | None = None):
        pc = cfg.plant
        self.seed = pc.seed if seed is None else int(seed)
        params_ss, noise_ss = np.random.SeedSequence(self.seed).spawn(2)
        prng = np.random.default_rng(params_ss)
        self._rng = np.random.default_rng(noise_ss)
        spread = pc.spread_pct / 100.0
        act = cfg.actuator
        #: Per-link valve constants c_w (6,), Coulomb (6,) kgf and viscous (6,) kgf/(cm/s) friction.
        self.c_w = act.c_w * (1.0 + spread * prng.uniform(-1.0, 1.0, 6))
        self.coulomb_kgf = pc.coulomb_friction_kgf * (1.0 + spread * prng.uniform(-1.0, 1.0, 6))
        self.viscous_kgf_s_cm = pc.viscous_friction_kgf_s_cm * (1.0 + spread * prng.uniform(-1.0, 1.0, 6))
        #: Sign of each gyro axis' bias (3,): ±1.
        self.gyro_bias_sign = np.where(prng.uniform(size=3) < 0.5, -1.0, 1.0)
        self._g_per_v = self.c_w / act.area_factor                 # g = c_w |u| / sqrt(a_1³+a_2³) per V
        self._u_max = act.u_max_v
        self._lag = pc.valve_lag_s
        self._spool = np.zeros(6)
        self._u = np.zeros(6)
        self._f_static = np.zeros(6)
        self._f_base = np.zeros(6)
        self._f_dyn = np.zeros(6)
        self._trend = np.zeros(6)
        self._W = np.zeros((6, 6))
        self._bias_walk = np.zeros(3)
        self._decay_cache: dict[float, np.ndarray] = {}
        super().__init__(cfg, payload, initial_pose)
        self._f_dyn = self._f_base.copy()
        self._sample(1.0 / cfg.control.rate_hz)

    # -- hydraulics ----------------------------------------------------------------------------

    def _valve(self, spool: np.ndarray):
        """Per-node valve terms for spool inputs (..., 6) V: direction sign (+1 push / −1 pull),
        capacity minus Coulomb friction c0 = p_s a_{1|2} − F_c (kgf), g = c_w|u_s|/sqrt(a_1³+a_2³)
        ((cm/s)/kgf^½), b·g and (b·g)²."""
        push = spool >= 0
        sgn = np.where(push, 1.0, -1.0)
        c0 = np.where(push, self._pa1, self._pa2) - self.coulomb_kgf
        g = self._g_per_v * np.abs(spool)
        bg = self.viscous_kgf_s_cm * g
        return sgn, c0, g, bg, bg * bg

    @staticmethod
    def _friction_speed(valve, f: np.ndarray):
        """Link speeds with friction from the flow equations (38)-(41) and the load equation.

        With M' = p_s a_1 + f − F_c (push; p_s a_2 − f − F_c for pull) the speed magnitude
        solves ξ̇²/g² + b ξ̇ = M', i.e. ξ̇ = 2M'g / (b g + sqrt(b² g² + 4M')) (the stable root);
        M' <= 0 is a stall, ξ̇ = 0. Returns (ξ̇ signed (..., 6) cm/s, M' (..., 6) kgf).
        """
        sgn, c0, g, bg, bg2 = valve
        mp = c0 + sgn * f
        m = np.maximum(mp, 0.0)
        den = np.maximum(bg + np.sqrt(bg2 + 4.0 * m), 1e-12)   # 0 only where m = g = 0
        return sgn * (2.0 * m * g / den), mp

    def _speed_sensitivity(self, valve, f: np.ndarray) -> np.ndarray:
        """∂ξ̇/∂u_s (..., 6), (cm/s)/V, of :meth:`_friction_speed` (>= 0 in both directions).

        d|ξ̇|/dg = 2M'(s − b g) / (s (b g + s)), s = sqrt(b²g² + 4M'); sqrt(M') at g = 0.
        """
        sgn, c0, g, bg, bg2 = valve
        m = np.maximum(c0 + sgn * f, 0.0)
        s = np.sqrt(bg2 + 4.0 * m)
        return (2.0 * self._g_per_v) * m * (s - bg) / np.maximum(s * (bg + s), 1e-24)

    def _refresh_forces(self, reset_trend: bool) -> None:
        f_s, f_base, W = self._mass.dynamics(self._frame, self._twist)
        self._trend = np.zeros(6) if reset_trend else f_base - self._f_base
        self._f_static, self._f_base, self._W = f_s, f_base, W
        if reset_trend:
            self._f_dyn = f_base.copy()

    def _advance(self, u: np.ndarray, dt: float) -> None:
        """Advance dt s with amplifier inputs u (6,) V held; saturation ±u_max_v, spool lag, friction."""
        t, frac, w = self._nodes(dt)
        u_sat = np.clip(u, -self._u_max, self._u_max)
        if self._lag > 0:
            decay = self._decay_cache.get(dt)
            if decay is None:
                if len(self._decay_cache) > 16:
                    self._decay_cache.clear()
                decay = self._decay_cache[dt] = np.exp(-t / self._lag)[:, None]
            spool = u_sat + (self._spool - u_sat) * decay           # first-order lag, exact for ZOH
            spool_rate = (u_sat - self._spool) * (decay / self._lag)
        else:
            spool = np.broadcast_to(u_sat, (t.size, 6))
            spool_rate = np.zeros((t.size, 6))
        trend = self._trend * (dt / self._last_dt) if self._last_dt else self._trend
        f_base = self._f_base + frac * trend
        valve = self._valve(spool)
        xi_ddot = self._speed_sensitivity(valve, f_base) * spool_rate   # quasi-static ξ̈, cm/s²
        f_dyn = f_base + xi_ddot @ self._W.T
        v, mp = self._friction_speed(valve, f_dyn)
        self._move_to(self._xi + w @ v)
        v_end = self._end_stops(v[-1])
        self._stalled = (spool[-1] != 0) & (mp[-1] <= 0)
        self._spool = spool[-1].copy()
        self._u = u
        self._xi_dot = v_end
        self._twist = self._frame.Jinv @ v_end
        self._time += dt
        self._last_dt = dt
        self._refresh_forces(reset_trend=False)
        # Inertial part at the end of the step, on the new pose's W.
        self._f_dyn = self._f_base + self._W @ xi_ddot[-1]
        self._sample(dt)

    def _rest(self) -> None:
        self._spool = np.zeros(6)
        self._u = np.zeros(6)
        self._trend = np.zeros(6)
        if not np.all(np.isfinite(self._bias_walk)):
            self._bias_walk = np.zeros(3)

    def _resample(self) -> None:
        self._sample(1.0 / self.cfg.control.rate_hz)

    # -- sensors -------------------------------------------------------------------------------

    def _gyro_bias_dps(self) -> np.ndarray:
        pc = self.cfg.plant
        decay = math.exp(-self._time / pc.gyro_bias_tau_s)
        level = pc.gyro_bias_warm_dps + (pc.gyro_bias_cold_dps - pc.gyro_bias_warm_dps) * decay
        return self.gyro_bias_sign * level + self._bias_walk

    def _sample(self, dt: float) -> None:
        """Sample the sensors at the end of a step of dt s (noise scaled to that sample interval)."""
        pc, s = self.cfg.plant, self.cfg.sensors
        z = self._rng.standard_normal(12)
        lvdt = s.lvdt_v_per_cm * self._xi + pc.lvdt_noise_v * z[:6]
        lsb = 2.0 * pc.adc_range_v / (1 << pc.adc_bits)
        half = 1 << (pc.adc_bits - 1)
        counts = np.minimum(np.maximum(np.rint(lvdt / lsb), -half), half - 1)   # two's complement ADC
        self._lvdt = counts * lsb
        # White rate noise of density N °/s/√Hz sampled every dt: σ = N/√dt (angle random walk N).
        self._bias_walk = self._bias_walk + pc.gyro_bias_walk_dps_rts * math.sqrt(dt) * z[9:12]
        dps = (np.degrees(self.body_rates) + self._gyro_bias_dps()
               + pc.gyro_noise_dps_rthz / math.sqrt(dt) * z[6:9])
        v_per_dps = s.gyro_full_scale_v / s.gyro_full_scale_dps
        fs = s.gyro_full_scale_v
        self._gyro = np.minimum(np.maximum(dps * v_per_dps, -fs), fs)

    def sensors(self) -> tuple[np.ndarray, np.ndarray]:
        """(lvdt_v (6,) V: 0.2 V/cm · ξ + noise, quantised by the ADC; gyro_v (3,) V: body rates +
        bias + noise, clipped at ±gyro_full_scale_v)."""
        return self._lvdt.copy(), self._gyro.copy()

    @property
    def dynamic_forces(self) -> np.ndarray:
        """True axial link forces f_P_ix including the inertia of platform, payload and links, kgf."""
        return self._f_dyn.copy()

    @property
    def spool(self) -> np.ndarray:
        """Valve spool positions as an equivalent input voltage (after saturation and lag), V (6,)."""
        return self._spool.copy()

    @property
    def gyro_bias_dps(self) -> np.ndarray:
        """The gyros' current true bias, °/s (3,)."""
        return self._gyro_bias_dps()


def trajectory_link_forces(cfg: Config, payload: Payload, times: np.ndarray,
                           poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Static and dynamic link forces along a prescribed motion (inverse dynamics), kgf.

    times (N,) s strictly increasing, poses (N, 6) cm/rad. The link speeds and accelerations are
    the finite-difference derivatives (second order, np.gradient) of the link lengths; the
    dynamic forces use the realistic plant's rigid-body model (platform, payload, links; see
    :meth:`MassModel.dynamics`). Returns (f_static (N, 6), f_dynamic (N, 6)). This is the
    paper's comparison ("static vs dynamic forces along the trajectory", section 11), free of
    sensor noise; where the motion has a kink (a velocity step) the finite-difference
    acceleration, and so the dynamic force, spikes at that sample.
    """
    times = np.asarray(times, dtype=float)
    poses = np.asarray(poses, dtype=float)
    if times.ndim != 1 or poses.shape != (times.size, 6) or times.size < 3:
        raise ValueError(f"need times (N,) and poses (N, 6) with N >= 3, got {times.shape} and {poses.shape}")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(poses))):
        raise NonFiniteInput("trajectory_link_forces: times and poses must be finite")
    if not np.all(np.diff(times) > 0):
        raise ValueError("trajectory_link_forces: times must be strictly increasing (s)")
    kin = PlantKinematics(Geometry.from_config(cfg))
    mass = MassModel(cfg, payload)
    frames = [kin.frame(q) for q in poses]
    lengths = np.array([fr.l for fr in frames])
    l_dot = np.gradient(lengths, times, axis=0, edge_order=2)
    l_ddot = np.gradient(l_dot, times, axis=0, edge_order=2)
    f_static = np.empty((times.size, 6))
    f_dynamic = np.empty((times.size, 6))
    for k, fr in enumerate(frames):
        f_s, f_base, W = mass.dynamics(fr, fr.Jinv @ l_dot[k])
        f_static[k] = f_s
        f_dynamic[k] = f_base + W @ l_ddot[k]
    return f_static, f_dynamic


PLANT_KINDS = ("ideal", "realistic")


def make_plant(kind: str, cfg: Config, payload: Payload | None = None, initial_pose: np.ndarray | None = None,
               seed: int | None = None) -> Plant:
    """The simulated plant of `kind` ("ideal" | "realistic") with the plant's own payload and an
    initial pose (6,) cm/rad (default: fully retracted, DEFAULT_INITIAL_POSE). `seed` (realistic
    only; default cfg.plant.seed) makes the per-link spread and the sensor noise reproducible.

    Raises ValueError for an unknown kind, LinkLengthError for an initial pose outside the link
    range, NonFiniteInput for a non-finite pose.
    """
    if kind == "ideal":
        return IdealPlant(cfg, payload, initial_pose)
    if kind == "realistic":
        return RealisticPlant(cfg, payload, initial_pose, seed=seed)
    raise ValueError(f"plant kind must be one of {PLANT_KINDS}, got {kind!r}")


__all__ = ["Plant", "IdealPlant", "RealisticPlant", "make_plant", "trajectory_link_forces", "PLANT_KINDS",
           "DEFAULT_INITIAL_POSE", "GRAVITY_CM_S2"]
