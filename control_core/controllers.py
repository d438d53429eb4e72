"""Controllers as objects: each validates its parameters once and computes the valve gains each cycle.

A controller turns the link errors e = r − ξ (cm) and the static link forces f (kgf) into gains
k (V/cm); the loop then applies u = k·e (eq. (45)) and the amplifier's saturation. The gains
come from the tested functions of :mod:`control_core.controller`.

Adding a controller: one class here with a ``name``, ``create`` (validating its parameter) and
``gains``, and one line in :data:`REGISTRY`; :data:`CONTROLLERS` (the API's list) follows.
"""
from __future__ import annotations

import math
from typing import Callable, ClassVar

import numpy as np

from .config import ActuatorConfig, Config
from .controller import computed_force_gain, constant_gain

__all__ = ["Controller", "ConstantGain", "ComputedForceGain", "REGISTRY", "CONTROLLERS", "build_controller",
           "check_name"]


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

    def params(self) -> dict:
        return {"controller": self.name, "gain": self.gain, "tau": self.tau}


class ConstantGain(Controller):
    """u = k·e with one constant gain k for every link, V/cm."""

    name = "constant"

    def __init__(self, gain: float):
        if not _finite_positive(gain):
            raise ValueError(f"gain must be a finite number > 0 V/cm, got {gain!r}")
        self.gain = float(gain)

    @classmethod
    def create(cls, cfg: Config, dt: float, gain: float | None = None, tau: float | None = None,
               default_tau: Callable[[], float] | None = None) -> "ConstantGain":
        return cls(cfg.control.k_star if gain is None else gain)

    def gains(self, f: np.ndarray, e: np.ndarray) -> np.ndarray:
        return constant_gain(self.gain, e)


class ComputedForceGain(Controller):
    """The computed-force gains of eq. (46) with the time constant τ (s), from the static forces."""

    name = "computed_force"

    def __init__(self, tau: float, act: ActuatorConfig, dt: float):
        if not _finite_positive(tau):
            raise ValueError(f"tau must be a finite number > 0 s, got {tau!r}")
        if tau < 2 * dt:
            raise ValueError(f"tau = {tau} s is below two control periods ({2 * dt} s): the loop cannot realise it")
        self.tau = float(tau)
        self.act = act

    @classmethod
    def create(cls, cfg: Config, dt: float, gain: float | None = None, tau: float | None = None,
               default_tau: Callable[[], float] | None = None) -> "ComputedForceGain":
        if tau is None:
            if default_tau is None:
                raise ValueError("tau must be given for the computed-force controller")
            tau = default_tau()
        return cls(tau, cfg.actuator, dt)

    def gains(self, f: np.ndarray, e: np.ndarray) -> np.ndarray:
        return computed_force_gain(self.tau, f, e, self.act)


#: name → controller class: the one place a controller is registered.
REGISTRY: dict[str, type[Controller]] = {c.name: c for c in (ConstantGain, ComputedForceGain)}
CONTROLLERS: tuple[str, ...] = tuple(REGISTRY)


def check_name(name: str) -> type[Controller]:
    cls = REGISTRY.get(name) if isinstance(name, str) else None
    if cls is None:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")
    return cls


def build_controller(name: str, cfg: Config, dt: float, gain: float | None = None, tau: float | None = None,
                     default_tau: Callable[[], float] | None = None) -> Controller:
    """The controller `name` with its parameter validated (ValueError naming it, value and unit).

    gain : V/cm, constant gain (None: ``control.k_star``). tau : s, computed force (None:
    ``default_tau()``, eq. (49)).
    """
    return check_name(name).create(cfg, dt, gain=gain, tau=tau, default_tau=default_tau)
