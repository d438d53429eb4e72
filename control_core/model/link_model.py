"""The per-link hydraulic model a calibration identifies (docs/SPEC.md section 12b).

Per link i: a null offset u0_i and a symmetric deadband d_i on the valve input, one first-order
spool lag T_v shared by all links, then the speed law

    extending (v >= 0):   ξ̇_i = c⁺_i · v · sqrt(p_s a_1 + f_i − F_i) / S
    retracting (v < 0):   ξ̇_i = c⁻_i · v · sqrt(p_s a_2 − f_i − F_i) / S

with f_i the static link force (section 7: positive pulls the link out), F_i = F_c,i + b_i |ξ̇_i|
the friction opposing the motion, p_s one effective supply pressure and S = sqrt(a_1³ + a_2³).
With the nominal values (:meth:`LinkModel.nominal`) it is (43)/(44) exactly.

The calibrated plant, the calibrated computed-force gain, the feedforward and the checks are all
written against :class:`LinkModel`; the identification fits its parameters. Pure: numpy only.
Units: V, s, cm, kgf; the valve constants in cm⁴ s⁻¹ V⁻¹ kgf^-½.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np

from ..config import ActuatorConfig

__all__ = ["LinkModel", "LINK_PARAMETERS", "SHARED_PARAMETERS"]

#: The per-link parameters: (field of LinkModel, name in a calibration document, unit, lower bound).
LINK_PARAMETERS: tuple[tuple[str, str, str, float], ...] = (
    ("c_push", "c_w_push", "cm⁴ s⁻¹ V⁻¹ kgf^-½", 0.0),
    ("c_pull", "c_w_pull", "cm⁴ s⁻¹ V⁻¹ kgf^-½", 0.0),
    ("coulomb_kgf", "coulomb_friction_kgf", "kgf", 0.0),
    ("viscous_kgf_s_cm", "viscous_friction_kgf_s_cm", "kgf per cm/s", 0.0),
    ("deadband_v", "deadband_v", "V", 0.0),
    ("null_offset_v", "null_offset_v", "V", -math.inf),
)
#: The parameters shared by the six links: (field, name in a calibration document, unit).
SHARED_PARAMETERS: tuple[tuple[str, str, str], ...] = (
    ("p_s", "p_s_kgf_cm2", "kgf/cm²"),
    ("valve_lag_s", "valve_lag_s", "s"),
)


def _six(name: str, value, lower: float) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(6, float(arr))
    if arr.shape != (6,):
        raise ValueError(f"{name}: expected one number or six (one per link), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        i = int(np.argmax(~np.isfinite(arr)))
        raise ValueError(f"{name}: link {i + 1} is {float(arr[i])}, not a finite number")
    strict = name.startswith("c_w")         # a valve constant must be > 0, the others >= their bound
    bad = arr <= lower if strict else arr < lower
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{name}: link {i + 1} is {arr[i]:g}, must be {'>' if strict else '>='} {lower:g}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class LinkModel:
    """The parameters of section 12b, per link (arrays of six) and shared; validated on creation
    (a ValueError names the parameter, the link and the value)."""

    a1_cm2: float
    a2_cm2: float
    c_push: np.ndarray
    c_pull: np.ndarray
    coulomb_kgf: np.ndarray
    viscous_kgf_s_cm: np.ndarray
    deadband_v: np.ndarray
    null_offset_v: np.ndarray
    p_s: float
    valve_lag_s: float = 0.0
    u_max_v: float = 10.0
    area_factor: float = field(init=False)

    def __post_init__(self) -> None:
        for name, doc, _unit, lower in LINK_PARAMETERS:
            object.__setattr__(self, name, _six(doc, getattr(self, name), lower))
        for name, low in (("a1_cm2", 0.0), ("a2_cm2", 0.0), ("p_s", 0.0), ("u_max_v", 0.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > low):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.valve_lag_s) and self.valve_lag_s >= 0):
            raise ValueError(f"valve_lag_s must be a finite number >= 0 s, got {self.valve_lag_s!r}")
        if np.any(self.deadband_v >= self.u_max_v):
            i = int(np.argmax(self.deadband_v >= self.u_max_v))
            raise ValueError(f"deadband_v: link {i + 1} is {self.deadband_v[i]:g} V, "
                             f"not below the valve range {self.u_max_v:g} V")
        object.__setattr__(self, "area_factor", math.sqrt(self.a1_cm2 ** 3 + self.a2_cm2 ** 3))

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def nominal(cls, act: ActuatorConfig) -> "LinkModel":
        """Table 1 without calibration: c⁺ = c⁻ = c_w, F_c = b = d = u0 = 0, T_v = 0: (43)/(44)."""
        zero = np.zeros(6)
        return cls(a1_cm2=act.a1_cm2, a2_cm2=act.a2_cm2, c_push=np.full(6, act.c_w), c_pull=np.full(6, act.c_w),
                   coulomb_kgf=zero, viscous_kgf_s_cm=zero, deadband_v=zero, null_offset_v=zero,
                   p_s=act.p_s_kgf_cm2, valve_lag_s=0.0, u_max_v=act.u_max_v)

    @classmethod
    def from_values(cls, act: ActuatorConfig, values: Mapping[str, object]) -> "LinkModel":
        """A model from document names (``c_w_push``, ``p_s_kgf_cm2``, … each one number or six);
        a name not given keeps its nominal value; an unknown name is a ValueError."""
        known = {doc: name for name, doc, _u, _l in LINK_PARAMETERS} | {doc: name for name, doc, _u in SHARED_PARAMETERS}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f"unknown link model parameter(s) {unknown}; known: {sorted(known)}")
        kwargs = {}
        for doc, v in values.items():
            name = known[doc]
            if name in ("p_s", "valve_lag_s"):
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ValueError(f"{doc} must be one number, got {v!r}")
                v = float(v)
            kwargs[name] = v
        return replace(cls.nominal(act), **kwargs)

    def values(self) -> dict[str, object]:
        """The parameters under their document names (lists of six per link, numbers shared)."""
        out: dict[str, object] = {doc: [float(x) for x in getattr(self, name)] for name, doc, _u, _l in LINK_PARAMETERS}
        out.update({doc: float(getattr(self, name)) for name, doc, _u in SHARED_PARAMETERS})
        return out

    @property
    def is_nominal_form(self) -> bool:
        """True when the model is (43)/(44) with possibly other c_w and p_s: no friction, deadband,
        offset, lag or push/pull asymmetry."""
        return (not self.coulomb_kgf.any() and not self.viscous_kgf_s_cm.any() and not self.deadband_v.any()
                and not self.null_offset_v.any() and self.valve_lag_s == 0.0
                and bool(np.array_equal(self.c_push, self.c_pull)))

    # -- the model -----------------------------------------------------------------------------

    def deadband(self, u: np.ndarray) -> np.ndarray:
        """u_db = sign(u − u0) · max(|u − u0| − d, 0), per link (the last axis), V."""
        w = np.asarray(u, dtype=float) - self.null_offset_v
        return np.sign(w) * np.maximum(np.abs(w) - self.deadband_v, 0.0)

    def inverse_deadband(self, w: np.ndarray) -> np.ndarray:
        """The command whose :meth:`deadband` is w (before saturation): u0 + w + d·sign(w); u0 at w = 0."""
        w = np.asarray(w, dtype=float)
        return self.null_offset_v + w + self.deadband_v * np.sign(w)

    def margins(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Push and pull margins with Coulomb friction, p_s a_1 + f − F_c and p_s a_2 − f − F_c, kgf."""
        f = np.asarray(f, dtype=float)
        return self.p_s * self.a1_cm2 + f - self.coulomb_kgf, self.p_s * self.a2_cm2 - f - self.coulomb_kgf

    def speed(self, v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Link speeds ξ̇ (cm/s, signed like v) for spool signals v (V, after deadband and lag) and
        static forces f (kgf), shapes (..., 6); and the radicand M − F_c of the direction (kgf).

        The stable root of |ξ̇|²/g² + b|ξ̇| = M − F_c, g = c|v|/S:
        |ξ̇| = 2(M − F_c) g / (b g + sqrt(b² g² + 4(M − F_c))); a radicand <= 0 is a stall (0), never NaN.
        """
        v = np.asarray(v, dtype=float)
        push, pull = self.margins(f)
        ext = v >= 0
        m = np.where(ext, push, pull)
        g = np.where(ext, self.c_push, self.c_pull) * np.abs(v) / self.area_factor
        bg = self.viscous_kgf_s_cm * g
        mp = np.maximum(m, 0.0)
        den = np.maximum(bg + np.sqrt(bg * bg + 4.0 * mp), 1e-12)
        return np.sign(v) * (2.0 * mp * g / den), m

    def spool_for_speed(self, xi_dot: np.ndarray, f: np.ndarray) -> np.ndarray:
        """The spool signal v (V) that gives link speed ξ̇ (cm/s) under the static force f (the
        inverse of :meth:`speed`): |v| = S |ξ̇| / (c sqrt(M − F_c − b|ξ̇|)). NaN where the speed is
        out of reach (radicand <= 0): callers check with ``np.isfinite``."""
        xi_dot = np.asarray(xi_dot, dtype=float)
        push, pull = self.margins(f)
        ext = xi_dot >= 0
        rad = np.where(ext, push, pull) - self.viscous_kgf_s_cm * np.abs(xi_dot)
        c = np.where(ext, self.c_push, self.c_pull)
        with np.errstate(invalid="ignore", divide="ignore"):
            mag = np.where(rad > 0, self.area_factor * np.abs(xi_dot) / (c * np.sqrt(np.where(rad > 0, rad, 1.0))),
                           np.where(xi_dot == 0, 0.0, np.nan))
        return np.sign(xi_dot) * mag

    def max_speeds(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Largest extension and retraction speeds (cm/s, >= 0) at v = ±(u_max − |u0| − d): the
        valve's range with the offset and the deadband removed."""
        reach = np.maximum(self.u_max_v - np.abs(self.null_offset_v) - self.deadband_v, 0.0)
        ext, _ = self.speed(reach * np.ones_like(np.asarray(f, dtype=float)), f)
        ret, _ = self.speed(-reach * np.ones_like(np.asarray(f, dtype=float)), f)
        return ext, -ret
