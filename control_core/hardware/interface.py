"""The driver interface (ros2_control's hardware interface, in miniature).

The loop calls ``read()`` once per control cycle, computes, then calls ``write(u)``; ``safe()``
closes every valve. Nothing else of a device is visible to the loop. The simulator and the UDP
hardware driver implement this same interface.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SensorFrame:
    """Raw sensor values, as the hardware gives them.

    Attributes
    ----------
    seq : sequence number of the frame (monotone; gaps mean lost frames).
    timestamp : s, the driver's (or I/O unit's) clock at sampling.
    lvdt_v : shape (6,), V; 0.2 V per cm of ξ_i (Table 1).
    gyro_v : shape (3,), V; body rates P (roll), Q (pitch), R (yaw), ±2.5 V ↔ ±50 °/s.
    lost : frames lost since the previous read (0 when none); the driver counts them.
    late : True when the frame arrived after its deadline (hardware driver).
    valid : False when no frame could be read at all this cycle (timeout); then the
        values are NaN and the loop must halt once such cycles span `safety.lost_frames_s`.
    fault : a fault the driver itself detected on the device or its link (the unit's watchdog
        tripped, valves disabled at the unit, a command not acknowledged, a unit restart, a
        protocol error); the loop halts at once with this text as the reason. None when healthy.
    """

    seq: int
    timestamp: float
    lvdt_v: np.ndarray
    gyro_v: np.ndarray
    lost: int = 0
    late: bool = False
    valid: bool = True
    fault: str | None = None
    extra: dict = field(default_factory=dict)

__all__ = ["SensorFrame", "Driver"]


class Driver(ABC):
    """One platform: real (over the network) or simulated (in-process)."""

    mode: str = "simulator"  # "simulator" | "hardware"
    #: True when read() blocks until the device's own clock delivers the next frame, so the
    #: loop should start each cycle at frame arrival rather than on deadlines of its own.
    paces_cycle: bool = False

    @abstractmethod
    def read(self) -> SensorFrame:
        """Sample the sensors once (blocks at most one control period)."""

    @abstractmethod
    def write(self, u: np.ndarray) -> None:
        """Command six valve voltages u, shape (6,), V. Must be finite; the loop guarantees it."""

    @abstractmethod
    def safe(self) -> None:
        """Close every valve at once (u = 0)."""

    def recover(self) -> None:
        """Called by the loop's reset, before it leaves a halt: bring the device back to a state
        from which a run can start. Raises (with the reason and what to do) when it cannot;
        the halt then stays latched. Default: nothing to do."""

    def close(self) -> None:
        """Release the device; the valves are made safe first."""
        self.safe()

    def set_payload(self, payload) -> None:
        """The payload the operator declared (`control_core.model.statics.Payload`). A simulator puts it
        on its simulated platform; real hardware carries what it carries: nothing to do (default)."""

    def truth(self) -> dict | None:
        """Simulator only: the plant's true state for logging/tests (pose, forces). None on hardware."""
        return None
