"""Controllers, eq. (45), (46), (49) (SPEC.md section 10).

u_i = k_i (r_i − ξ_i). Gains in V/cm, τ in s, forces in kgf.
"""
from __future__ import annotations

import math

import numpy as np

from .config import ActuatorConfig
from .errors import LoadMarginFault


def tau_from_k_star(k_star: float, f_star: float, act: ActuatorConfig) -> float:
    """τ from eq. (49): τ = sqrt(a_1³ + a_2³) / (k* c_w sqrt(p_s a_1 + f*)), s.

    k_star : V/cm. f_star : the static link force of the balanced case, kgf (negative in
    compression; −57.4245 kgf at z = 80 cm gives τ = 0.1629 s with k* = 1.8).
    """
    margin = act.push_capacity + f_star
    if not margin > 0:
        raise LoadMarginFault(f"tau: push margin p_s·a_1 + f* = {margin:.3f} kgf <= 0")
    if not (k_star > 0 and math.isfinite(k_star)):
        raise ValueError(f"k_star must be a finite gain > 0 V/cm, got {k_star!r}")
    return act.area_factor / (k_star * act.c_w * math.sqrt(margin))


def constant_gain(k: float, error: np.ndarray) -> np.ndarray:
    """Constant gains k_i = k for every link, shape like error, V/cm."""
    return np.full(np.shape(error), float(k))


def computed_force_gain(tau: float, f_p: np.ndarray, error: np.ndarray, act: ActuatorConfig) -> np.ndarray:
    """The computed-force gains of eq. (46), shape (6,), V/cm.

    k_i = sqrt(a_1³+a_2³)/(τ c_w sqrt(p_s a_1 + f_P_ix)) where r_i − ξ_i >= 0 (push), and with
    sqrt(p_s a_2 − f_P_ix) where r_i − ξ_i < 0 (pull). Raises LoadMarginFault when the margin
    of the direction asked for is <= 0.
    """
    f_p = np.asarray(f_p, dtype=float)
    margin = np.where(np.asarray(error) >= 0.0, act.push_capacity + f_p, act.pull_capacity - f_p)
    if not (margin > 0.0).all():  # NaN fails too
        i = int(np.argmax(~(margin > 0)))
        raise LoadMarginFault(f"link {i + 1}: load margin {margin[i]:.3f} kgf <= 0, no gain can be computed",
                              link=i + 1, margin=float(margin[i]))
    return (act.area_factor / (tau * act.c_w)) / np.sqrt(margin)


def control_signal(k: np.ndarray, r: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """u_i = k_i (r_i − ξ_i), eq. (45): shape (6,), V (before saturation)."""
    return k * (r - xi)
