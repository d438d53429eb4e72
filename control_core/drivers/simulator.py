"""The simulator driver: the simulated plant in-process, behind the one driver interface.

``read()`` advances the plant by one control period (dt = 1/cfg.control.rate_hz unless given)
with the valve voltages last written, held (zero-order hold), then samples the sensors: a
frame is what the I/O unit would have sampled at the end of that period. ``write(u)`` only
stores u; it refuses a wrong shape or a NaN/inf (ValueError) and then closes every valve, so no
NaN is ever integrated. ``truth()`` exposes the plant's true state for logs and tests; the loop
must not use it.
"""
from __future__ import annotations

import math
import threading

import numpy as np

from ..config import Config
from ..errors import NonFiniteInput
from ..plant import Plant, make_plant
from ..statics import Payload
from .base import Driver, SensorFrame


class SimulatorDriver(Driver):
    """The simulated platform as a :class:`~control_core.drivers.base.Driver`.

    Parameters
    ----------
    cfg : the configuration (plant parameters in cfg.plant).
    plant : "realistic" (default) | "ideal", or a ready :class:`~control_core.plant.Plant`.
    payload : the plant's payload (point masses in {P}); the loop's statics payload is separate.
    initial_pose : (6,) cm/rad; default the fully retracted [0, 0, 65, 0, 0, 0].
    seed : realistic plant's seed (default cfg.plant.seed).
    dt : control period, s (default 1 / cfg.control.rate_hz).
    """

    mode = "simulator"

    def __init__(self, cfg: Config, plant: str | Plant = "realistic", payload: Payload | None = None,
                 initial_pose: np.ndarray | None = None, seed: int | None = None, dt: float | None = None):
        self.cfg = cfg
        if isinstance(plant, Plant):
            self.plant = plant
            if payload is not None:
                plant.set_payload(payload)
        else:
            self.plant = make_plant(plant, cfg, Payload() if payload is None else payload, initial_pose, seed=seed)
        self.dt = 1.0 / cfg.control.rate_hz if dt is None else float(dt)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"simulator control period dt must be a finite time > 0 s, got {dt!r}")
        self._u = np.zeros(6)
        self._lock = threading.Lock()
        self._seq = 0

    @property
    def kind(self) -> str:
        """The plant's fidelity: "ideal" | "realistic"."""
        return self.plant.kind

    @property
    def valves(self) -> np.ndarray:
        """The valve voltages held now, V (6,)."""
        with self._lock:
            return self._u.copy()

    def read(self) -> SensorFrame:
        """Advance one control period with the held valve voltages, then sample (SensorFrame).

        seq counts the frames from 1; timestamp is the plant time at sampling, s.
        """
        with self._lock:
            u = self._u
        self.plant._advance(u, self.dt)     # u was validated by write() (or is the safe zero)
        lvdt, gyro = self.plant.sensors()
        self._seq += 1
        return SensorFrame(seq=self._seq, timestamp=self.plant.time, lvdt_v=lvdt, gyro_v=gyro)

    def write(self, u: np.ndarray) -> None:
        """Hold valve voltages u, shape (6,), V, from the next read() on.

        A wrong shape, a non-number, NaN or inf raises ValueError (NonFiniteInput for NaN/inf,
        naming the valve) and sets every valve to zero.
        """
        try:
            arr = np.array(u, dtype=float)
        except (TypeError, ValueError):
            self.safe()
            raise ValueError(f"valve voltages must be 6 numbers in V, got {u!r}; valves set to zero") from None
        if arr.shape != (6,):
            self.safe()
            raise ValueError(f"valve voltages must have shape (6,) V, got shape {arr.shape}; valves set to zero")
        bad = ~np.isfinite(arr)
        if bad.any():
            self.safe()
            i = int(np.argmax(bad))
            raise NonFiniteInput(f"valve voltage u{i + 1} is not finite ({arr[i]} V); valves set to zero")
        with self._lock:
            self._u = arr

    def safe(self) -> None:
        """Close every valve (u = 0) at once; effective from the next read()."""
        with self._lock:
            self._u = np.zeros(6)

    def set_payload(self, payload: Payload) -> None:
        """Change the plant's payload (the loop's statics payload is separate)."""
        self.plant.set_payload(payload)

    def truth(self) -> dict:
        """The plant's true state: pose (6,) cm/rad, xi (6,) cm, static_forces (6,) kgf,
        dynamic_forces (6,) kgf, time s; also xi_dot (6,) cm/s, stalled (6,) bool, valves (6,) V."""
        p = self.plant
        return {"pose": p.pose, "xi": p.xi, "static_forces": p.static_forces,
                "dynamic_forces": p.dynamic_forces, "time": p.time,
                "xi_dot": p.xi_dot, "stalled": p.stalled, "valves": self.valves}
