"""Controllers, eq. (45), (46), (49) (docs/SPEC.md section 10).

u_i = k_i (r_i − ξ_i). Gains in V/cm, τ in s, forces in kgf.
"""
from __future__ import annotations

import math

import numpy as np

from ..config import ActuatorConfig
from ..errors import LoadMarginFault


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
    """The computed-force gains of eq. (46), shape like f_p (usually (6,)), V/cm.

    k_i = sqrt(a_1³+a_2³)/(τ c_w sqrt(p_s a_1 + f_P_ix)) where r_i − ξ_i >= 0 (push), and with
    sqrt(p_s a_2 − f_P_ix) where r_i − ξ_i < 0 (pull). Raises LoadMarginFault when the margin
    of the direction asked for is <= 0.
    """
    f_p = np.asarray(f_p, dtype=float)
    error = np.asarray(error, dtype=float)
    scale = act.area_factor / (tau * act.c_w)   # sqrt(a_1³ + a_2³)/(τ c_w), V·kgf^½/cm
    if f_p.ndim == 1 and f_p.shape == error.shape and f_p.shape[0] <= 16:
        # One link at a time with floats: for six links this is several times faster than the
        # numpy expression below (which handles any shape) and gives the same numbers.
        push_cap, pull_cap = act.push_capacity, act.pull_capacity
        gains = []
        for i, (f, e) in enumerate(zip(f_p.tolist(), error.tolist())):
            margin = push_cap + f if e >= 0.0 else pull_cap - f
            if not margin > 0.0:  # NaN fails too
                raise LoadMarginFault(f"link {i + 1}: load margin {margin:.3f} kgf <= 0, no gain can be computed",
                                      link=i + 1, margin=float(margin))
            gains.append(scale / math.sqrt(margin))
        return np.array(gains)
    margin = np.where(error >= 0.0, act.push_capacity + f_p, act.pull_capacity - f_p)
    if not (margin > 0.0).all():  # NaN fails too
        where = np.unravel_index(int(np.argmax(~(margin > 0))), margin.shape)
        link = int(where[-1]) + 1 if where else 1
        sample = f"sample {tuple(int(w) for w in where[:-1])}, " if len(where) > 1 else ""
        raise LoadMarginFault(f"{sample}link {link}: load margin {float(margin[where]):.3f} kgf <= 0, "
                              "no gain can be computed", link=link, margin=float(margin[where]))
    return scale / np.sqrt(margin)


def control_signal(k: np.ndarray, r: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """u_i = k_i (r_i − ξ_i), eq. (45): shape (6,), V (before saturation)."""
    return k * (r - xi)


def feedforward_voltage(f_p: np.ndarray, rdot: np.ndarray, act: ActuatorConfig) -> np.ndarray:
    """The valve voltage that moves each link at the reference's speed ṙ under its static load:
    v_i = sqrt(a_1³+a_2³)·ṙ_i/(c_w sqrt(p_s a_1 + f_P_ix)) extending (ṙ_i >= 0), with
    sqrt(p_s a_2 − f_P_ix) retracting: the inverse of (43)/(44), equal to k_i·τ·ṙ_i with k_i of
    (46) for any τ (docs/SPEC.md section 21). ṙ in cm/s, V; LoadMarginFault as (46)."""
    rdot = np.asarray(rdot, dtype=float)
    return computed_force_gain(1.0, f_p, rdot, act) * rdot


# -- with a calibration: the link model of docs/SPEC.md section 12b ------------------------------

def calibrated_computed_force_gain(tau: float, f_p: np.ndarray, error: np.ndarray, model) -> np.ndarray:
    """(46) with the calibrated values of each link (docs/SPEC.md section 12b), (6,) V/cm:

    k_i = sqrt(a_1³+a_2³) / (τ c⁺_i sqrt(p_s a_1 + f_i − F_c,i)) where r_i − ξ_i >= 0, and with
    c⁻_i and sqrt(p_s a_2 − f_i − F_c,i) where r_i − ξ_i < 0. `model` a
    :class:`~control_core.model.link_model.LinkModel`. LoadMarginFault when the margin with
    friction of the direction asked for is <= 0.
    """
    f_p = np.asarray(f_p, dtype=float)
    error = np.asarray(error, dtype=float)
    push, pull = model.margins(f_p)
    ext = error >= 0.0
    margin = np.where(ext, push, pull)
    if not (margin > 0.0).all():  # NaN fails too
        i = int(np.argmax(~(margin > 0.0)))
        raise LoadMarginFault(f"link {i + 1}: load margin with friction {float(margin[i]):.3f} kgf <= 0, "
                              "no gain can be computed", link=i + 1, margin=float(margin[i]))
    c = np.where(ext, model.c_push, model.c_pull)
    return model.area_factor / (tau * c * np.sqrt(margin))


def calibrated_tau(k_star: float, f_star: np.ndarray, model) -> float:
    """τ from (49) with the calibrated values (docs/SPEC.md section 12b), s: the largest of
    τ_i = sqrt(a_1³+a_2³) / (k* c⁺_i sqrt(p_s a_1 + f*_i − F_c,i)), so that no link is asked to
    be faster than the constant gain k* makes it at the calibration pose. LoadMarginFault when a
    margin with friction is <= 0."""
    if not (k_star > 0 and math.isfinite(k_star)):
        raise ValueError(f"k_star must be a finite gain > 0 V/cm, got {k_star!r}")
    push, _pull = model.margins(np.broadcast_to(np.asarray(f_star, dtype=float), (6,)))
    if not (push > 0).all():
        i = int(np.argmax(~(push > 0)))
        raise LoadMarginFault(f"tau: link {i + 1}: push margin with friction p_s·a_1 + f* − F_c = "
                              f"{float(push[i]):.3f} kgf <= 0")
    return float(np.max(model.area_factor / (k_star * model.c_push * np.sqrt(push))))


def calibrated_feedforward_voltage(f_p: np.ndarray, rdot: np.ndarray, model) -> np.ndarray:
    """The spool signal that moves each link at the reference's speed ṙ (cm/s) under its static
    load with the calibrated model (:meth:`LinkModel.spool_for_speed`, friction included), V;
    LoadMarginFault where that speed is out of reach."""
    v = model.spool_for_speed(rdot, f_p)
    if not np.all(np.isfinite(v)):
        i = int(np.argmax(~np.isfinite(v)))
        raise LoadMarginFault(f"link {i + 1}: the reference's speed {float(np.asarray(rdot)[i]):.3f} cm/s is out of "
                              "reach of the calibrated valve under its load", link=i + 1, margin=0.0)
    return v
