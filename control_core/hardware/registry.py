"""The driver registry: one function builds a Driver from a URL, chosen by the URL's scheme.

=============================================  ==========  ===========================================
URL                                            mode        driver
=============================================  ==========  ===========================================
``sim:ideal``, ``sim:realistic[?seed=N]``      simulator   the simulated plant in-process
``sim:calibrated?file=FILE[&seed=N]``          simulator   the realistic plant with a calibration's model
``udp://HOST:PORT``                            hardware    the console's own I/O unit protocol (UDP)
``modbus-tcp://HOST[:PORT][?unit=N]``          hardware    a Modbus TCP analog I/O unit (port 502)
=============================================  ==========  ===========================================

A new driver is its module and one registration: a :func:`register` call with its scheme, mode,
URL parser and builder (the builder may be named as ``"package.module:function"``, imported when
a driver of that scheme is first built), or the :func:`registers` decorator on the builder. The
URL parts have parsers of their own for a new driver's parser: :func:`network_url` (
``scheme://HOST:PORT?...``), :func:`opaque_url` (``scheme:TARGET?...``), :func:`int_param`.
A bad URL raises :class:`DriverUrlError` naming the part that is wrong (scheme, host, port, a
query parameter) and what is accepted. Driver modules are imported only when a driver of theirs
is built, so a simulator console never imports the network libraries of the hardware drivers.
docs/ARCHITECTURE.md, "A new driver", shows the steps.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Callable
from urllib.parse import parse_qsl, urlencode, urlsplit

from ..config import Config
from ..errors import ControlCoreError
from .interface import Driver

__all__ = ["DriverUrl", "DriverUrlError", "DriverKind", "register", "registers", "unregister",
           "parse_driver_url", "driver_mode", "build_driver", "simulator_url", "schemes", "network_url",
           "opaque_url", "query_params", "int_param"]

MODBUS_DEFAULT_PORT = 502


class DriverUrlError(ControlCoreError):
    """A driver URL that names no registered driver or is malformed (the message names the part)."""


@dataclass(frozen=True)
class DriverUrl:
    """A parsed, validated driver URL.

    scheme : the registry key ("sim", "udp", "modbus-tcp").
    target : sim: the plant kind; network drivers: the host.
    port : network drivers: the port (default filled in); None for the simulator.
    params : the query parameters, validated and converted by the driver kind's parser.
    """

    url: str
    scheme: str
    target: str
    port: int | None = None
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class DriverKind:
    """One registry entry: a scheme, the mode the loop reports for it, how its URL is parsed and
    how the driver is built: ``build(url: DriverUrl, cfg, *, payload, initial_pose) -> Driver``,
    a callable or the text ``"package.module:function"`` (imported at the first build)."""

    scheme: str
    mode: str
    example: str
    parse: Callable[[str], DriverUrl]
    build: Callable[..., Driver] | str

    def builder(self) -> Callable[..., Driver]:
        """The build function (a ``"module:function"`` reference is imported now)."""
        if callable(self.build):
            return self.build
        module, _, name = self.build.partition(":")
        return getattr(importlib.import_module(module), name)


_REGISTRY: dict[str, DriverKind] = {}


def register(kind: DriverKind) -> None:
    """Add a driver kind (a scheme registered twice is refused)."""
    if kind.scheme in _REGISTRY:
        raise ValueError(f"driver scheme {kind.scheme!r} is already registered")
    if kind.mode not in ("simulator", "hardware"):
        raise ValueError(f"driver mode must be 'simulator' or 'hardware', got {kind.mode!r}")
    if isinstance(kind.build, str) and (kind.build.count(":") != 1 or not all(kind.build.split(":"))):
        raise ValueError(f"driver builder {kind.build!r} must be a callable or 'package.module:function'")
    if not isinstance(kind.build, str) and not callable(kind.build):
        raise ValueError(f"driver builder of scheme {kind.scheme!r} must be a callable, got {kind.build!r}")
    _REGISTRY[kind.scheme] = kind


def registers(scheme: str, mode: str, example: str, parse: Callable[[str], DriverUrl]):
    """Decorator form of :func:`register` for a builder function::

        @registers("replay", "simulator", "replay:NAME", parse_replay)
        def build(url, cfg, *, payload=None, initial_pose=None): ...
    """
    def decorate(build: Callable[..., Driver]) -> Callable[..., Driver]:
        register(DriverKind(scheme, mode, example, parse, build))
        return build
    return decorate


def unregister(scheme: str) -> None:
    """Remove a registered driver kind (KeyError naming the scheme when it is not registered)."""
    if scheme not in _REGISTRY:
        raise KeyError(f"driver scheme {scheme!r} is not registered (registered: {', '.join(_REGISTRY)})")
    del _REGISTRY[scheme]


def schemes() -> tuple[str, ...]:
    """The registered schemes, in registration order."""
    return tuple(_REGISTRY)


def _kind(url: str) -> DriverKind:
    if not isinstance(url, str) or not url.strip():
        raise DriverUrlError(f"driver URL must be a non-empty text such as "
                             f"{', '.join(k.example for k in _REGISTRY.values())}; got {url!r}")
    scheme = urlsplit(url).scheme
    kind = _REGISTRY.get(scheme)
    if kind is None:
        known = ", ".join(f"{k.scheme} ({k.example})" for k in _REGISTRY.values())
        raise DriverUrlError(f"driver URL {url!r}: unknown scheme {scheme or '(none)'!r}; known: {known}")
    return kind


def parse_driver_url(url: str) -> DriverUrl:
    """Validate a driver URL; DriverUrlError naming the wrong part."""
    return _kind(url).parse(url)


def driver_mode(url: str) -> str:
    """"simulator" or "hardware" for a valid driver URL (DriverUrlError otherwise)."""
    kind = _kind(url)
    kind.parse(url)
    return kind.mode


def build_driver(url: str, cfg: Config, *, payload=None, initial_pose=None) -> Driver:
    """The Driver a URL names, configured from `cfg`.

    payload, initial_pose : the simulated plant's own payload (point masses in {P}) and start
    pose (6,) cm/rad; ignored by hardware drivers (the real platform carries what it carries).
    """
    kind = _kind(url)
    return kind.builder()(kind.parse(url), cfg, payload=payload, initial_pose=initial_pose)


def simulator_url(plant: str, seed: int | None = None, calibration: str | None = None) -> str:
    """The URL of the simulator with plant kind `plant`; `seed` applies to the realistic and the
    calibrated plant (the ideal plant has no randomness), `calibration` (a document file) to the
    calibrated plant, which needs it."""
    if plant == "calibrated":
        if calibration is None:
            raise DriverUrlError("the calibrated plant needs a calibration document file (--calibration FILE)")
        query = urlencode({"file": str(calibration), **({} if seed is None else {"seed": int(seed)})})
        return f"sim:calibrated?{query}"
    if plant == "realistic" and seed is not None:
        return f"sim:realistic?seed={int(seed)}"
    return f"sim:{plant}"


# ------------------------------------------------------------------ URL parts
def query_params(url: str, query: str, allowed: dict[str, Callable[[str, str], object]]) -> dict:
    """Query parameters of `url`, each converted by its parser; unknown or repeated ones refused."""
    out: dict = {}
    if not query:
        return out
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=True)
    except ValueError:
        raise DriverUrlError(f"driver URL {url!r}: query {query!r} is not of the form name=value&...") from None
    for name, value in pairs:
        if name not in allowed:
            ok = ", ".join(allowed) if allowed else "none"
            raise DriverUrlError(f"driver URL {url!r}: unknown parameter {name!r} (accepted: {ok})")
        if name in out:
            raise DriverUrlError(f"driver URL {url!r}: parameter {name!r} given twice")
        out[name] = allowed[name](url, value)
    return out


def int_param(name: str, lo: int, hi: int | None, what: str):
    """A query parameter parser: a decimal integer in lo..hi (hi None: no upper bound); `what`
    names it in the error."""
    def parse(url: str, text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            value = None
        if value is None or value < lo or (hi is not None and value > hi):
            rng = f"{lo}..{hi}" if hi is not None else f">= {lo}"
            raise DriverUrlError(f"driver URL {url!r}: {name}={text!r}: {what} must be an integer in {rng}")
        return value
    return parse


def network_url(url: str, scheme: str, default_port: int | None, params: dict) -> DriverUrl:
    """``scheme://HOST[:PORT][?query]`` validated: target = the host, the port (default_port when
    it is omitted; None: a port is required), the query by `params` (name → parser)."""
    parts = urlsplit(url)
    form = f"{scheme}://HOST{'[:PORT]' if default_port else ':PORT'}"
    if not url.startswith(f"{scheme}://"):
        raise DriverUrlError(f"driver URL {url!r}: expected {form}")
    if parts.username is not None or parts.password is not None:
        raise DriverUrlError(f"driver URL {url!r}: no user or password allowed (expected {form})")
    try:
        port = parts.port
    except ValueError:
        raise DriverUrlError(f"driver URL {url!r}: port must be an integer in 1..65535") from None
    if not parts.hostname:
        raise DriverUrlError(f"driver URL {url!r}: host is missing (expected {form})")
    if port is None:
        if default_port is None:
            raise DriverUrlError(f"driver URL {url!r}: port is missing (expected {form})")
        port = default_port
    if not 1 <= port <= 65535:
        raise DriverUrlError(f"driver URL {url!r}: port {port} is outside 1..65535")
    if parts.path not in ("", "/"):
        raise DriverUrlError(f"driver URL {url!r}: unexpected path {parts.path!r} (expected {form})")
    if parts.fragment:
        raise DriverUrlError(f"driver URL {url!r}: unexpected fragment #{parts.fragment}")
    return DriverUrl(url, scheme, parts.hostname, port, query_params(url, parts.query, params))


def opaque_url(url: str, scheme: str, params: dict) -> DriverUrl:
    """``scheme:TARGET[?query]`` validated (no //, no fragment, a non-empty target): target =
    TARGET, no port, the query by `params` (name → parser)."""
    parts = urlsplit(url)
    if parts.netloc or url.startswith(f"{scheme}://"):
        raise DriverUrlError(f"driver URL {url!r}: write {scheme}:TARGET (no //)")
    if not parts.path:
        raise DriverUrlError(f"driver URL {url!r}: the target after {scheme}: is missing")
    if parts.fragment:
        raise DriverUrlError(f"driver URL {url!r}: unexpected fragment #{parts.fragment}")
    return DriverUrl(url, scheme, parts.path, None, query_params(url, parts.query, params))


# ------------------------------------------------------------------ the built-in drivers
_PLANTS = ("ideal", "realistic", "calibrated")


def _file_param(url: str, text: str) -> str:
    if not text.strip():
        raise DriverUrlError(f"driver URL {url!r}: file= must name a calibration document file")
    return text


def _parse_sim(url: str) -> DriverUrl:
    parts = urlsplit(url)
    if parts.netloc or url.startswith("sim://"):
        raise DriverUrlError(f"driver URL {url!r}: write sim:ideal, sim:realistic or sim:calibrated?file=FILE (no //)")
    plant = parts.path
    if plant not in _PLANTS:
        raise DriverUrlError(f"driver URL {url!r}: plant {plant or '(none)'!r} must be one of {', '.join(_PLANTS)}")
    if parts.fragment:
        raise DriverUrlError(f"driver URL {url!r}: unexpected fragment #{parts.fragment}")
    allowed = {"seed": int_param("seed", 0, None, "the realistic plant's seed")} if plant != "ideal" else {}
    if plant == "calibrated":
        allowed["file"] = _file_param
    params = query_params(url, parts.query, allowed)
    if plant == "calibrated" and "file" not in params:
        raise DriverUrlError(f"driver URL {url!r}: the calibrated plant needs file=FILE (a calibration document)")
    return DriverUrl(url, "sim", plant, None, params)


def _parse_udp(url: str) -> DriverUrl:
    return network_url(url, "udp", None, {})


def _parse_modbus(url: str) -> DriverUrl:
    return network_url(url, "modbus-tcp", MODBUS_DEFAULT_PORT,
                       {"unit": int_param("unit", 0, 255, "the Modbus unit id")})


# One registration per driver; each builder is imported at the first build of its scheme.
register(DriverKind("sim", "simulator", "sim:realistic?seed=1", _parse_sim,
                    "control_core.hardware.sim.driver:build_from_url"))
register(DriverKind("udp", "hardware", "udp://HOST:PORT", _parse_udp,
                    "control_core.hardware.udp.driver:build_from_url"))
register(DriverKind("modbus-tcp", "hardware", "modbus-tcp://HOST:PORT?unit=1", _parse_modbus,
                    "control_core.hardware.modbus.driver:build_from_url"))
