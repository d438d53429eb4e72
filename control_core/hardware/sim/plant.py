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
:mod:`control_core.hardware.sim.rigid_body`; this module integrates them over time.

Units: cm, kgf, s, V, rad. Mass in kgf·s²/cm (a mass of m kg weighs m kgf; its mass is
m / g_c with g_c = 980.665 cm/s²).

The common part of both plants and their integration scheme are in :mod:`control_core.hardware.sim.plant_base`,
the realistic plant (its dynamics) in :mod:`control_core.hardware.sim.plant_realistic`.
"""
from __future__ import annotations

import numpy as np

from ...config import Config
from ...errors import NonFiniteInput
from ...model.geometry import Geometry
from ...model.orientation import rates_to_gyro_volts
from .plant_base import DEFAULT_INITIAL_POSE, NONE_STALLED, Plant
from .plant_realistic import RealisticPlant
from .rigid_body import GRAVITY_CM_S2, MassModel, PlantKinematics
from ...model.statics import Payload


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
            self._stalled = NONE_STALLED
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
               seed: int | None = None, link_model=None) -> Plant:
    """The simulated plant of `kind` ("ideal" | "realistic") with the plant's own payload and an
    initial pose (6,) cm/rad (default: fully retracted, DEFAULT_INITIAL_POSE). `seed` (realistic
    only; default cfg.plant.seed) makes the per-link spread and the sensor noise reproducible.
    `link_model` (realistic only): the plant's hydraulics given explicitly (a
    :class:`~control_core.model.link_model.LinkModel`, no spread applied).

    Raises ValueError for an unknown kind, LinkLengthError for an initial pose outside the link
    range, NonFiniteInput for a non-finite pose.
    """
    if kind == "ideal":
        if link_model is not None:
            raise ValueError("the ideal plant is the paper's model: a link model needs the realistic plant")
        return IdealPlant(cfg, payload, initial_pose)
    if kind == "realistic":
        return RealisticPlant(cfg, payload, initial_pose, seed=seed, link_model=link_model)
    raise ValueError(f"plant kind must be one of {PLANT_KINDS}, got {kind!r}")


__all__ = ["Plant", "IdealPlant", "RealisticPlant", "make_plant", "trajectory_link_forces", "PLANT_KINDS",
           "DEFAULT_INITIAL_POSE", "GRAVITY_CM_S2"]
