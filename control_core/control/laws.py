"""Controllers as objects: each validates its parameters once and computes the valve gains each cycle.

A controller turns the link errors e = r − ξ (cm) and the static link forces f (kgf) into gains
k (V/cm); the loop then applies u = k·e (eq. (45)) and the amplifier's saturation. The gains
come from the tested functions of :mod:`control_core.control.gains`.

Adding a controller: one class here with a ``name``, ``create`` (validating its parameter) and
``gains``, and one line in :data:`REGISTRY`; :data:`CONTROLLERS` (the API's list) follows.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np

from ..config import ActuatorConfig, Config
from .gains import calibrated_computed_force_gain, computed_force_gain, constant_gain

__all__ = ["Controller", "ConstantGain", "ComputedForceGain", "REGISTRY", "CONTROLLERS", "build_controller",
           "check_name", "ParameterLimitError", "ParameterRange", "parameter_ranges", "parameter_violations",
           "check_parameters"]


def _finite_positive(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0


class Controller:
    """Base of the control laws. ``gain`` (V/cm) and ``tau`` (s) are the parameters a run's
    metrics report (None where the law has none)."""

    name: ClassVar[str] = ""
    gain: float | None = None
    tau: float | None = None

    def gains(self, f: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The gains k (V/cm, shape (6,)) for static forces f (kgf) and link errors e (cm).
        Raises LoadMarginFault when no gain can be computed."""
        raise NotImplementedError

    def output(self, u: np.ndarray) -> np.ndarray:
        """The valve command for the law's u = k·e before saturation (V): u itself unless the law
        compensates the valves' offset and deadband."""
        return u

    def params(self) -> dict:
        return {"controller": self.name, "gain": self.gain, "tau": self.tau}


class ConstantGain(Controller):
    """u = k·e with one constant gain k for every link, V/cm. The paper's model-free law: with a
    calibration active it stays as it is (no offset or deadband compensation; docs/SPEC.md
    section 12b), only its feedforward uses the calibrated valves."""

    name = "constant"

    def __init__(self, gain: float):
        if not _finite_positive(gain):
            raise ValueError(f"gain must be a finite number > 0 V/cm, got {gain!r}")
        self.gain = float(gain)

    @classmethod
    def create(cls, cfg: Config, dt: float, gain: float | None = None, tau: float | None = None,
               default_tau: Callable[[], float] | None = None, model=None) -> "ConstantGain":
        return cls(cfg.control.k_star if gain is None else gain)

    def gains(self, f: np.ndarray, e: np.ndarray) -> np.ndarray:
        return constant_gain(self.gain, e)


class ComputedForceGain(Controller):
    """The computed-force gains of eq. (46) with the time constant τ (s), from the static forces.

    model : a calibration's :class:`~control_core.model.link_model.LinkModel` (None: Table 1):
        then (46) with each link's c⁺/c⁻, p_s and Coulomb friction, and the output compensated
        for the valve's null offset and deadband (docs/SPEC.md section 12b)."""

    name = "computed_force"

    def __init__(self, tau: float, act: ActuatorConfig, dt: float, model=None):
        if not _finite_positive(tau):
            raise ValueError(f"tau must be a finite number > 0 s, got {tau!r}")
        if tau < 2 * dt:
            raise ValueError(f"tau = {tau} s is below two control periods ({2 * dt} s): the loop cannot realise it")
        self.tau = float(tau)
        self.act = act
        self.model = model

    @classmethod
    def create(cls, cfg: Config, dt: float, gain: float | None = None, tau: float | None = None,
               default_tau: Callable[[], float] | None = None, model=None) -> "ComputedForceGain":
        if tau is None:
            if default_tau is None:
                raise ValueError("tau must be given for the computed-force controller")
            tau = default_tau()
        return cls(tau, cfg.actuator, dt, model)

    def gains(self, f: np.ndarray, e: np.ndarray) -> np.ndarray:
        if self.model is not None:
            return calibrated_computed_force_gain(self.tau, f, e, self.model)
        return computed_force_gain(self.tau, f, e, self.act)

    def output(self, u: np.ndarray) -> np.ndarray:
        if self.model is None:
            return u
        return self.model.inverse_deadband(u)    # the deadband's and the offset's inverse, then saturation


class ParameterLimitError(ValueError):
    """A controller parameter outside ``[limits.controller]``. ``items``: one per offending value,
    ``{"message", "field", "value", "limit", "unit"}`` (the console's error items)."""

    def __init__(self, items: list[dict]):
        super().__init__("; ".join(i["message"] for i in items))
        self.items = items


@dataclass(frozen=True)
class ParameterRange:
    """The admissible values [lo, hi] of one controller parameter, in ``unit``, and how the
    configuration states them (``stated``: in multiples of k* for the gain)."""

    field: str
    lo: float
    hi: float
    unit: str
    stated: str


def parameter_ranges(cfg: Config) -> dict[str, ParameterRange]:
    """The controller limits of ``[limits.controller]`` as ranges, the one definition behind
    :func:`parameter_violations` and the bounds the API's schema states: the constant gain
    within [gain_min_k_star, gain_max_k_star]·k* (V/cm), τ within [tau_min_s, tau_max_s] (s)."""
    lim = cfg.limits.controller
    lo, hi = cfg.gain_range
    return {"gain": ParameterRange("gain", lo, hi, "V/cm",
                                   f"within [{lim.gain_min_k_star:g}, {lim.gain_max_k_star:g}] k*"),
            "tau": ParameterRange("tau", lim.tau_min_s, lim.tau_max_s, "s",
                                  f"within [{lim.tau_min_s:g}, {lim.tau_max_s:g}] s")}


def parameter_violations(cfg: Config, gain: float | None, tau: float | None) -> list[dict]:
    """The controller limits, the one definition every entry point uses (a run, a stream, a
    mode's own controller): a constant gain within [gain_min_k_star, gain_max_k_star]·k* (V/cm)
    and a τ within [tau_min_s, tau_max_s] (s), whichever controller they are given with. A
    value given is checked; None is not. Returns one item per value outside (empty: within)."""
    lim = cfg.limits.controller
    ranges = parameter_ranges(cfg)
    items = []
    if gain is not None:
        lo, hi = ranges["gain"].lo, ranges["gain"].hi
        if not (_finite_positive(gain) and lo <= gain <= hi):
            bound = hi if _finite_positive(gain) and gain > hi else lo
            items.append({"message": f"gain: {gain:g} V/cm is outside the constant gain range [{lo:.4g}, {hi:.4g}] "
                                     f"V/cm ([{lim.gain_min_k_star:g}, {lim.gain_max_k_star:g}] × k* = "
                                     f"{cfg.control.k_star:g} V/cm)" if isinstance(gain, (int, float))
                          else f"gain: {gain!r} is not a number of V/cm",
                          "field": "gain", "value": _plain(gain), "limit": round(bound, 12), "unit": "V/cm"})
    if tau is not None:
        lo, hi = ranges["tau"].lo, ranges["tau"].hi
        if not (_finite_positive(tau) and lo <= tau <= hi):
            bound = hi if _finite_positive(tau) and tau > hi else lo
            periods = lim.tau_min_s * cfg.control.rate_hz
            items.append({"message": f"tau: {tau:g} s is outside the range [{lim.tau_min_s:g}, {lim.tau_max_s:g}] s "
                                     f"the valves can follow (the smallest is {periods:g} control periods at "
                                     f"{cfg.control.rate_hz:g} Hz)" if isinstance(tau, (int, float))
                          else f"tau: {tau!r} is not a number of s",
                          "field": "tau", "value": _plain(tau), "limit": bound, "unit": "s"})
    return items


def check_parameters(cfg: Config, gain: float | None, tau: float | None) -> None:
    """ParameterLimitError for a gain or τ outside ``[limits.controller]`` (see `parameter_violations`)."""
    items = parameter_violations(cfg, gain, tau)
    if items:
        raise ParameterLimitError(items)


def _plain(v):
    """A value as it can go into a JSON error item (a non-finite number as None)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


#: name → controller class: the one place a controller is registered.
REGISTRY: dict[str, type[Controller]] = {c.name: c for c in (ConstantGain, ComputedForceGain)}
CONTROLLERS: tuple[str, ...] = tuple(REGISTRY)


def check_name(name: str) -> type[Controller]:
    cls = REGISTRY.get(name) if isinstance(name, str) else None
    if cls is None:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")
    return cls


def build_controller(name: str, cfg: Config, dt: float, gain: float | None = None, tau: float | None = None,
                     default_tau: Callable[[], float] | None = None, model=None) -> Controller:
    """The controller `name` with its parameters validated against ``[limits.controller]``
    (`check_parameters`: the given values, and the law's own parameter once resolved, a default
    included; ParameterLimitError, a ValueError, naming field, value, limit and unit).

    gain : V/cm, constant gain (None: ``control.k_star``). tau : s, computed force (None:
    ``default_tau()``, eq. (49)). model : the active calibration's link model (None: nominal).
    """
    cls = check_name(name)
    check_parameters(cfg, gain, tau)
    extra = {} if model is None else {"model": model}
    law = cls.create(cfg, dt, gain=gain, tau=tau, default_tau=default_tau, **extra)
    check_parameters(cfg, law.gain, law.tau)
    return law
