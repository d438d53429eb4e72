"""The realistic simulated plant: valves, friction, rigid-body link forces, imperfect sensors.

Realistic dynamics (docs/SPEC.md section 12)
---------------------------------------
The incompressible hydraulics set the motion, the rigid bodies set the forces:

* link speeds from the orifice and continuity equations (38)-(41) with the load equation with
  friction, p_1 a_1 − p_2 a_2 = −f_P_ix + F_c + b|ξ̇| (push; mirrored for pull). With
  g = c_w |u_s| / sqrt(a_1³ + a_2³) this is the quadratic ξ̇²/g² + b ξ̇ = M − F_c in the speed,
  M the load margin of (43)/(44), solved in closed form (:meth:`LinkModel.speed`, section 12b,
  with push/pull valve constants and one effective supply pressure); the valve input passes the
  null offset and the deadband after saturation, before the spool lag;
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

import numpy as np

from ...config import Config
from .plant_base import Plant
from ...model.link_model import LinkModel
from ...model.statics import Payload

__all__ = ["RealisticPlant", "configured_link_model"]


def configured_link_model(cfg: Config, k_valve=1.0, k_coulomb=1.0, k_viscous=1.0) -> LinkModel:
    """The link model of ``[plant]`` (docs/SPEC.md section 12b): each per-link value one number or
    six, the valve constants defaulting to actuator.c_w and the supply pressure to actuator.p_s;
    the spread factors (6,) multiply the valve constants (push and pull alike) and the friction."""
    pc, act = cfg.plant, cfg.actuator
    return LinkModel(
        a1_cm2=act.a1_cm2, a2_cm2=act.a2_cm2,
        c_push=np.array(pc.per_link("c_w_push", act.c_w)) * k_valve,
        c_pull=np.array(pc.per_link("c_w_pull", act.c_w)) * k_valve,
        coulomb_kgf=np.array(pc.per_link("coulomb_friction_kgf")) * k_coulomb,
        viscous_kgf_s_cm=np.array(pc.per_link("viscous_friction_kgf_s_cm")) * k_viscous,
        deadband_v=np.array(pc.per_link("deadband_v")), null_offset_v=np.array(pc.per_link("null_offset_v")),
        p_s=act.p_s_kgf_cm2 if pc.p_s_kgf_cm2 is None else float(pc.p_s_kgf_cm2),
        valve_lag_s=pc.valve_lag_s, u_max_v=act.u_max_v)


class RealisticPlant(Plant):
    """Rigid-body forces, the link model of section 12b (valves, deadband, offset, friction, one
    effective supply pressure, spool lag), valve saturation, per-link spread, sensor errors.

    Deterministic for a seed (numpy Generator): one stream draws the per-link parameters, an
    independent one the sensor noise, so the noise does not depend on how many parameters exist.

    link_model : the plant's hidden hydraulics given explicitly (no spread applied); default the
        model of ``[plant]`` (each value one number or six) with the seeded spread on the valve
        constants and the friction.
    """

    kind = "realistic"

    def __init__(self, cfg: Config, payload: Payload | None = None, initial_pose: np.ndarray | None = None,
                 seed: int | None = None, link_model: LinkModel | None = None):
        pc = cfg.plant
        self.seed = pc.seed if seed is None else int(seed)
        params_ss, noise_ss = np.random.SeedSequence(self.seed).spawn(2)
        prng = np.random.default_rng(params_ss)
        self._rng = np.random.default_rng(noise_ss)
        spread = pc.spread_pct / 100.0
        k_valve, k_coulomb, k_viscous = ((1.0 + spread * prng.uniform(-1.0, 1.0, 6)) for _ in range(3))
        #: Sign of each gyro axis' bias (3,): ±1.
        self.gyro_bias_sign = np.where(prng.uniform(size=3) < 0.5, -1.0, 1.0)
        if link_model is None:
            link_model = configured_link_model(cfg, k_valve, k_coulomb, k_viscous)
        elif (link_model.a1_cm2, link_model.a2_cm2, link_model.u_max_v) != (
                cfg.actuator.a1_cm2, cfg.actuator.a2_cm2, cfg.actuator.u_max_v):
            raise ValueError("link_model: its areas a1, a2 and valve range u_max_v must be the actuator's "
                             f"({cfg.actuator.a1_cm2}, {cfg.actuator.a2_cm2} cm², {cfg.actuator.u_max_v} V)")
        #: The plant's hidden hydraulics (docs/SPEC.md section 12b).
        self.model = link_model
        self._u_max = cfg.actuator.u_max_v
        self._lag = link_model.valve_lag_s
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

    # -- the link model's values -----------------------------------------------------------------

    @property
    def c_w(self) -> np.ndarray:
        """Per-link valve constants when extending (6,), cm⁴ s⁻¹ V⁻¹ kgf^-½."""
        return self.model.c_push

    @property
    def coulomb_kgf(self) -> np.ndarray:
        """Per-link Coulomb friction (6,), kgf."""
        return self.model.coulomb_kgf

    @property
    def viscous_kgf_s_cm(self) -> np.ndarray:
        """Per-link viscous friction (6,), kgf per cm/s."""
        return self.model.viscous_kgf_s_cm

    # -- hydraulics ----------------------------------------------------------------------------

    def _speed_sensitivity(self, spool: np.ndarray, f: np.ndarray) -> np.ndarray:
        """∂ξ̇/∂v (..., 6), (cm/s)/V, of :meth:`LinkModel.speed` (>= 0 in both directions).

        With g = c|v|/S: d|ξ̇|/dg = 2M'(s − b g) / (s (b g + s)), s = sqrt(b²g² + 4M'), M' the
        radicand of the direction (margin minus Coulomb friction, 0 when stalled).
        """
        m = self.model
        push, pull = m.margins(f)
        ext = spool >= 0
        c_per_v = np.where(ext, m.c_push, m.c_pull) / m.area_factor
        mp = np.maximum(np.where(ext, push, pull), 0.0)
        bg = m.viscous_kgf_s_cm * c_per_v * np.abs(spool)
        s = np.sqrt(bg * bg + 4.0 * mp)
        return (2.0 * c_per_v) * mp * (s - bg) / np.maximum(s * (bg + s), 1e-24)

    def _refresh_forces(self, reset_trend: bool) -> None:
        f_s, f_base, W = self._mass.dynamics(self._frame, self._twist)
        self._trend = np.zeros(6) if reset_trend else f_base - self._f_base
        self._f_static, self._f_base, self._W = f_s, f_base, W
        if reset_trend:
            self._f_dyn = f_base.copy()

    def _advance(self, u: np.ndarray, dt: float) -> None:
        """Advance dt s with amplifier inputs u (6,) V held; saturation ±u_max_v, spool lag, friction."""
        t, frac, w = self._nodes(dt)
        u_sat = self.model.deadband(np.clip(u, -self._u_max, self._u_max))   # offset and deadband, then the lag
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
        xi_ddot = self._speed_sensitivity(spool, f_base) * spool_rate   # quasi-static ξ̈, cm/s²
        f_dyn = f_base + xi_ddot @ self._W.T
        v, mp = self.model.speed(spool, f_dyn)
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
        """Valve spool positions as an equivalent input voltage (after saturation, offset and
        deadband, and lag), V (6,)."""
        return self._spool.copy()

    @property
    def load_margins(self) -> tuple[np.ndarray, np.ndarray]:
        """(p_s a_1 + f, p_s a_2 − f) of the true (dynamic) forces with the plant's effective
        supply pressure, kgf, shapes (6,)."""
        f = self.dynamic_forces
        return self.model.p_s * self.model.a1_cm2 + f, self.model.p_s * self.model.a2_cm2 - f

    @property
    def gyro_bias_dps(self) -> np.ndarray:
        """The gyros' current true bias, °/s (3,)."""
        return self._gyro_bias_dps()
