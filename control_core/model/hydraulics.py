"""The hydraulic link model, eq. (43)/(44) (docs/SPEC.md section 9).

Single-rod cylinder behind a proportional valve, incompressible oil, no leakage, no friction.
Velocities in cm/s, forces in kgf, valve voltages in V.
"""
from __future__ import annotations

import numpy as np

from ..config import ActuatorConfig
from ..errors import LoadMarginFault

__all__ = [
    "load_margins", "check_margins", "link_velocity", "max_link_speeds",
]


def load_margins(f_p: np.ndarray, act: ActuatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Push and pull load margins p_s·a_1 + f_P_ix and p_s·a_2 − f_P_ix, kgf, shapes like f_p.

    They are the radicands of (43) and (44): a margin <= 0 means the link cannot push
    (resp. pull) its load.
    """
    f_p = np.asarray(f_p, dtype=float)
    return act.push_capacity + f_p, act.pull_capacity - f_p


def _first_bad(ok: np.ndarray) -> tuple[tuple[int, ...], int, str]:
    """Index, link number (1-6, the last axis) and a "sample (...), " prefix for the first False."""
    where = np.unravel_index(int(np.argmax(~ok)), ok.shape)
    sample = f"sample {tuple(int(w) for w in where[:-1])}, " if len(where) > 1 else ""
    return where, int(where[-1]) + 1 if where else 1, sample


def check_margins(f_p: np.ndarray, act: ActuatorConfig) -> None:
    """Raise LoadMarginFault naming the first link (1-6) whose push or pull margin is <= 0 (or NaN).

    f_p : shape (6,) or (N, 6), kgf; for (N, 6) the message names the sample too.
    """
    push, pull = load_margins(f_p, act)
    ok = (push > 0) & (pull > 0)
    if ok.all():
        return
    where, link, sample = _first_bad(ok)
    if not push[where] > 0:
        raise LoadMarginFault(f"{sample}link {link} cannot push its load: p_s·a_1 + f = {float(push[where]):.3f} kgf <= 0",
                              link=link, margin=float(push[where]))
    raise LoadMarginFault(f"{sample}link {link} cannot pull its load: p_s·a_2 − f = {float(pull[where]):.3f} kgf <= 0",
                          link=link, margin=float(pull[where]))


def link_velocity(u: np.ndarray, f_p: np.ndarray, act: ActuatorConfig,
                  c_w: np.ndarray | float | None = None) -> np.ndarray:
    """ξ̇_i from eq. (43) (u_i >= 0) and (44) (u_i < 0): shape like u, cm/s.

    u : valve voltages, V. f_p : static link forces, kgf. c_w : per-link valve constants
    (default: the config's). Raises LoadMarginFault when the margin of the direction asked for
    is <= 0 (never a NaN).
    """
    u = np.asarray(u, dtype=float)
    push, pull = load_margins(f_p, act)
    margin = np.where(u >= 0, push, pull)
    ok = margin > 0  # NaN (a NaN force) fails too
    if not ok.all():
        where, link, sample = _first_bad(ok)
        kind = "push" if np.broadcast_to(u, margin.shape)[where] >= 0 else "pull"
        raise LoadMarginFault(f"{sample}link {link} cannot {kind}: load margin {float(margin[where]):.3f} kgf <= 0",
                              link=link, margin=float(margin[where]))
    cw = act.c_w if c_w is None else c_w
    return cw * np.sqrt(margin) / act.area_factor * u


def max_link_speeds(f_p: np.ndarray, act: ActuatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Largest extension and retraction speeds (cm/s, both >= 0) at full valve input ±u_max_v.

    A margin <= 0 gives speed 0 in that direction.
    """
    push, pull = load_margins(f_p, act)
    k = act.c_w * act.u_max_v / act.area_factor
    return k * np.sqrt(np.clip(push, 0, None)), k * np.sqrt(np.clip(pull, 0, None))
