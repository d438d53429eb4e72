"""Operating modes outside a trajectory run: park, engage, move to a pose, hold, and streaming.

One :class:`MotionTask` is the platform's current non-run motion. Each control cycle the loop
asks it for the reference pose (:meth:`MotionTask.reference`): one step of the jerk-limited
generator (:class:`control_core.motion.MotionGenerator`), checked against the on-line envelope
(:class:`control_core.motion.Envelope`) before it becomes the reference. A generated pose that
would leave the envelope is not followed: the reference stays at the last admissible pose (the
generator is put at rest there) and a warning names the limit and the value. Streamed targets
are checked when they arrive; one outside the envelope is not taken (the last admissible target
is kept) and counted as limited.

States (control_core.states): ``parking`` → ``parked`` (valves zero at the park pose), ``moving``
→ ``holding`` (closed-loop at the target), ``streaming`` (following streamed targets; no
target for ``stream_timeout_ms`` → hold in place, for ``stream_park_s`` → park).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .config import Config
from .controllers import Controller
from .kinematics import Geometry, inverse_kinematics
from .motion import Envelope, EnvelopeVerdict, MotionGenerator, MotionLimits

__all__ = ["MotionTask", "StreamCounters", "pose_from_config", "stream_rate", "hold_due", "is_finite_pose",
           "check_source", "parse_udp_source", "canonical_source"]


def parse_udp_source(source: str) -> tuple[str, int]:
    """``"udp:HOST:PORT"`` (HOST an IPv4 address literal, PORT 1-65535) → (host, port), the
    address as the listener (IPv4) sees a datagram's sender. ValueError naming what is wrong."""
    import ipaddress

    if not isinstance(source, str) or not source.startswith("udp:") or len(source) > 64:
        raise ValueError(f"source: {source!r} is not udp:HOST:PORT (an IP address and a port)")
    host, sep, port = source[4:].rpartition(":")
    try:
        addr = ipaddress.IPv4Address(host)
    except ValueError:
        raise ValueError(f"source: {source!r}: {host!r} is not an IPv4 address (udp:HOST:PORT, HOST as the "
                         f"datagrams' sender address, e.g. 127.0.0.1)") from None
    if not (sep and port.isascii() and port.isdigit() and 1 <= int(port) <= 65535):
        raise ValueError(f"source: {source!r}: the port must be a number 1-65535")
    return str(addr), int(port)


def check_source(source: str | None) -> None:
    """None (the first sender is bound) or a valid ``udp:HOST:PORT`` (`parse_udp_source`)."""
    if source is not None:
        parse_udp_source(source)


def canonical_source(source: str) -> str:
    """The form in which the loop names a UDP sender: ``udp:HOST:PORT`` with the address as parsed."""
    host, port = parse_udp_source(source)
    return f"udp:{host}:{port}"


def pose_from_config(values) -> np.ndarray:
    """A configured pose [x, y, z cm, alpha, beta, gamma deg] → the loop's units (cm, rad)."""
    q = np.array(values, dtype=float)
    q[3:] = np.radians(q[3:])
    return q


@dataclass
class StreamCounters:
    """Streamed targets: received, limited (outside the envelope, not followed), dropped (refused
    before the loop: a second source, a garbled datagram, foreign datagrams counted by the
    listener), and the source in use: named by the operator (``named``) or the first sender
    after the start (or after an accept of a new source)."""

    source: str | None = None
    named: bool = False
    received: int = 0
    limited: int = 0
    dropped: int = 0
    last_cycle: int | None = None
    rate_hz: float = 0.0
    held: bool = False

    def as_dict(self) -> dict:
        return {"source": self.source, "named": self.named, "received": self.received, "limited": self.limited,
                "dropped": self.dropped, "rate_hz": self.rate_hz, "held": self.held}


@dataclass
class MotionTask:
    """The current park / engage / move / hold / stream motion of the platform.

    kind : "park" | "move" (engage is a move to the neutral pose) | "hold" | "stream".
    controller : the law that drives the valves (control_core.controllers). tau : the motion's
    computed-force time constant, s (what a park after a lost stream uses again).
    """

    kind: str
    controller: Controller
    tau: float | None
    generator: MotionGenerator
    envelope: Envelope
    target: np.ndarray
    length_margin: float | None = None
    label: str = ""
    last_ok: np.ndarray | None = None
    last_lengths: np.ndarray | None = None
    finished: bool = False
    waypoints: list = field(default_factory=list)
    path_margin: float = 0.0
    stream: StreamCounters = field(default_factory=StreamCounters)

    @classmethod
    def create(cls, kind: str, cfg: Config, geom: Geometry, envelope: Envelope, start: np.ndarray,
               target: np.ndarray, controller: Controller, tau: float | None,
               speed_scale: float = 1.0, label: str = "") -> "MotionTask":
        limits = MotionLimits.from_config(cfg)
        if speed_scale != 1.0:
            limits = limits.scaled(speed_scale)
        gen = MotionGenerator(limits, envelope.dt)
        gen.reset(start)
        target = np.asarray(target, float).copy()
        waypoints = [target]
        margin = None
        if kind == "park":
            # Parking ends at the fully retracted stop, where only the range check's tolerance
            # applies. A straight approach from a tilted pose would take one link past its stop
            # before the others arrive, so it goes first to a level pose above the park pose, then
            # straight down (every link shortening together).
            margin = -cfg.links.length_tolerance_cm
            above = target + np.array([0.0, 0.0, cfg.motion.park_approach_cm, 0.0, 0.0, 0.0])
            if not np.allclose(np.asarray(start, float), target, atol=1e-6):
                waypoints = [above, target]
        gen.set_target(waypoints[0])
        path_margin = -(cfg.links.length_tolerance_cm + cfg.safety.sensor_range_margin_cm)
        return cls(kind, controller, tau, gen, envelope, target, margin, label,
                   last_ok=np.asarray(start, float).copy(), last_lengths=inverse_kinematics(geom, start),
                   waypoints=waypoints[1:], path_margin=path_margin)

    def admissible(self, pose: np.ndarray) -> EnvelopeVerdict:
        """The envelope's verdict on a target pose (cm, rad), static rules only."""
        return self.envelope.check(pose, None, self.length_margin)[0]

    def retarget(self, target: np.ndarray) -> None:
        self.target = np.asarray(target, float).copy()
        self.waypoints = []
        self.generator.set_target(self.target)
        self.finished = False

    def reference(self, warnings: list[str]) -> np.ndarray:
        """One cycle: the next admissible reference pose (cm, rad)."""
        step = self.generator.step()
        # Targets are admitted with the envelope's margin (`admissible`); the generated path
        # between admitted poses is held to the range the on-line check itself allows.
        verdict, lengths = self.envelope.check(step.pose, self.last_lengths, self.path_margin)
        if not verdict.ok:
            # Not followed: the reference stays at the last admissible pose, at rest, still aimed
            # where it was going (a stream's next target, or a move's, retried from here).
            warnings.append(f"envelope: {verdict.message}; holding the last admissible pose")
            aim = self.generator.target
            self.generator.reset(self.last_ok)
            self.generator.set_target(aim if aim is not None else self.last_ok)
            self.finished = False
            return self.last_ok.copy()
        self.last_ok = step.pose
        self.last_lengths = lengths
        self.finished = step.finished and not self.waypoints
        if step.finished and self.waypoints:
            self.generator.set_target(self.waypoints.pop(0))
        return step.pose

    def settled(self, r: np.ndarray, xi: np.ndarray, tolerance_cm: float) -> bool:
        """At the final target (not merely held at the envelope) with every link within
        ``tolerance_cm`` of its reference."""
        return (self.finished and float(np.max(np.abs(self.last_ok - self.target))) < 1e-9
                and float(np.max(np.abs(r - xi))) <= tolerance_cm)

    def seconds_left(self) -> float:
        return 0.0 if self.finished else max(0.0, self.generator.duration())


def stream_rate(counters: StreamCounters, cycle: int, dt: float) -> None:
    """Update the received-target rate (Hz) with an exponential average over about 1 s."""
    if counters.last_cycle is not None and cycle > counters.last_cycle:
        inst = 1.0 / ((cycle - counters.last_cycle) * dt)
        a = min(1.0, (cycle - counters.last_cycle) * dt)
        counters.rate_hz = inst if counters.rate_hz == 0 else (1 - a) * counters.rate_hz + a * inst
    counters.last_cycle = cycle


def hold_due(counters: StreamCounters, cycle: int, dt: float, timeout_s: float) -> bool:
    return counters.last_cycle is not None and (cycle - counters.last_cycle) * dt > timeout_s


def is_finite_pose(q) -> bool:
    a = np.asarray(q, float)
    return a.shape == (6,) and all(math.isfinite(v) for v in a.tolist())
