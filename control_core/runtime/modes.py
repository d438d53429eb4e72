"""Operating modes outside a trajectory run: what the park / engage / move / hold / stream
controllers (control_core.runtime.controllers) share with the server's edge: configured poses in
the loop's units, a streamed pose's sender (``udp:HOST:PORT``) and the stream's counters.

States (control_core.runtime.states): ``parking`` → ``parked`` (valves zero at the park pose), ``moving``
→ ``holding`` (closed-loop at the target), ``streaming`` (following streamed targets; no
target for ``stream_timeout_ms`` → hold in place, for ``stream_park_s`` → park). Each cycle a
motion controller takes one step of the jerk-limited generator checked against the on-line
envelope (control_core.runtime.controllers.path).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


__all__ = ["StreamCounters", "pose_from_config", "stream_rate", "hold_due", "is_finite_pose",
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
