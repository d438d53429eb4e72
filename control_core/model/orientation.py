"""Orientation from strapdown rate gyros, eq. (34)-(37) (docs/SPEC.md section 8).

Gyro voltages in V (±2.5 V ↔ ±50 °/s, Table 1), body rates in rad/s, angles in rad.
Body rates are [P, Q, R]: roll, pitch, yaw rates about the axes of {P}.
"""
from __future__ import annotations

import math

import numpy as np

from ..config import SensorsConfig
from ..errors import NonFiniteInput
from .geometry import body_rate_matrix, euler_rates_from_body

__all__ = [
    "gyro_volts_to_rates", "rates_to_gyro_volts", "euler_rates", "body_rates", "integrate_step",
    "GyroOrientation",
]


def gyro_volts_to_rates(volts: np.ndarray, sensors: SensorsConfig) -> np.ndarray:
    """Body rates [P, Q, R] in rad/s from gyro voltages shape (3,) in V (Table 1 scaling)."""
    dps_per_v = sensors.gyro_full_scale_dps / sensors.gyro_full_scale_v
    return np.radians(np.asarray(volts, dtype=float) * dps_per_v)


def rates_to_gyro_volts(rates: np.ndarray, sensors: SensorsConfig) -> np.ndarray:
    """Inverse of :func:`gyro_volts_to_rates`: rad/s → V (no clipping)."""
    v_per_dps = sensors.gyro_full_scale_v / sensors.gyro_full_scale_dps
    return np.degrees(np.asarray(rates, dtype=float)) * v_per_dps


def euler_rates(angles: np.ndarray, body_rates: np.ndarray) -> np.ndarray:
    """[α̇, β̇, γ̇] from body rates [P, Q, R], eq. (36); rad/s, angles [α, β, γ] in rad.

    α̇ = (Q sin γ + R cos γ)/cos β, β̇ = Q cos γ − R sin γ, γ̇ = P + tan β (Q sin γ + R cos γ).
    """
    _, beta, gamma = angles
    P, Q, R = body_rates
    return np.array(euler_rates_from_body(beta, gamma, P, Q, R))


def body_rates(angles: np.ndarray, angle_rates: np.ndarray) -> np.ndarray:
    """Body rates [P, Q, R] from Euler angle rates, eq. (35); rad/s."""
    _, beta, gamma = angles
    return body_rate_matrix(beta, gamma) @ np.asarray(angle_rates, dtype=float)


def integrate_step(angles: np.ndarray, body_rates_now: np.ndarray, dt: float) -> np.ndarray:
    """One step of eq. (37): [α, β, γ]_n = [α, β, γ]_{n−1} + (36)(angles_{n−1}, rates_n)·Δt."""
    return np.asarray(angles, dtype=float) + euler_rates(angles, body_rates_now) * dt


class GyroOrientation:
    """On-line orientation by eq. (37) with the bias of the initial test removed.

    Feed ``add_bias_sample`` at rest during the initial test, then ``finish_initial_test``;
    then ``update(volts, dt)`` each cycle returns [α, β, γ] in rad.
    """

    def __init__(self, sensors: SensorsConfig, angles: np.ndarray | None = None):
        self.sensors = sensors
        self.angles = np.zeros(3) if angles is None else np.array(angles, dtype=float)
        self.bias_v = np.zeros(3)
        self._sum = np.zeros(3)
        self._n = 0

    def add_bias_sample(self, volts: np.ndarray) -> None:
        """Accumulate one gyro sample (V) taken at rest ("initial testing")."""
        v = np.asarray(volts, dtype=float)
        if not np.all(np.isfinite(v)):
            raise NonFiniteInput(f"gyro sample is not finite: {v}")
        self._sum += v
        self._n += 1

    def finish_initial_test(self) -> np.ndarray:
        """Fix the bias as the mean of the samples (V, shape (3,)) and return it."""
        if self._n:
            self.bias_v = self._sum / self._n
        self._sum = np.zeros(3)
        self._n = 0
        return self.bias_v

    @property
    def bias_samples(self) -> int:
        return self._n

    def reset(self, angles: np.ndarray) -> None:
        """Set the current orientation (rad), e.g. from full FK at rest."""
        self.angles = np.array(angles, dtype=float)

    def update(self, volts: np.ndarray, dt: float) -> np.ndarray:
        """Integrate one cycle, eq. (37), from gyro voltages (V) with the bias removed. Returns (3,) rad.

        Raises NonFiniteInput naming the axis (P, Q, R) when a reading is NaN or infinite; the
        integrated angles are then left unchanged (a NaN would otherwise stick in them forever).
        """
        v0, v1, v2 = np.asarray(volts, dtype=float).tolist()
        b0, b1, b2 = np.asarray(self.bias_v, dtype=float).tolist()
        k = math.radians(self.sensors.gyro_full_scale_dps / self.sensors.gyro_full_scale_v)
        p, q, r = (v0 - b0) * k, (v1 - b1) * k, (v2 - b2) * k
        if not (math.isfinite(p) and math.isfinite(q) and math.isfinite(r)):
            i = [math.isfinite(p), math.isfinite(q), math.isfinite(r)].index(False)
            raise NonFiniteInput(f"gyro {'PQR'[i]} reading is not finite ({[v0, v1, v2][i]} V)")
        alpha, beta, gamma = self.angles.tolist()
        da, db, dg = euler_rates_from_body(beta, gamma, p, q, r)   # eq. (36) at the previous angles
        self.angles = np.array([alpha + da * dt, beta + db * dt, gamma + dg * dt])
        return self.angles
