"""The realistic simulated plant: valves, friction, rigid-body link forces, imperfect sensors.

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

import numpy as np

from ...config import Config
from .plant_base import Plant
from ...model.statics import Payload

__all__ = ["RealisticPlant"]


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
