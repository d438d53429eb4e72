"""The simulator driver: the simulated plant in-process, behind the one driver interface.

``read()`` advances the plant by one control period (dt = 1/cfg.control.rate_hz unless given)
with the valve voltages last written, held (zero-order hold), then samples the sensors: a
frame is what the I/O unit would have sampled at the end of that period. ``write(u)`` only
stores u; it refuses a wrong shape or a NaN/inf (ValueError) and then closes every valve, so no
NaN is ever integrated. ``truth()`` exposes the plant's true state for logs and tests; the loop
must not use it.

A command the console did not give, for tests and demonstrations: ``external_command(u)`` drives
the valves with u whatever the console writes (a foreign master, a valve stuck open) until
``external_command(None)``.

Sensor faults for tests and demonstrations: ``inject(kind, link, value)`` corrupts one channel of
every frame from the next read() on, until ``clear_faults()`` (a broken sensor stays broken
across a reset). ``recover()``, called by the loop's reset, puts a plant whose state stopped
being finite back at rest.
"""
from __future__ import annotations

import math
import threading

import numpy as np

from ...config import Config
from ...errors import ControlCoreError, NonFiniteInput
from .plant import DEFAULT_INITIAL_POSE, Plant, make_plant
from ...model.statics import Payload
from ..interface import Driver, SensorFrame

#: Sensor faults `SimulatorDriver.inject` knows: kind → (channel family, what `value` is).
FAULT_KINDS = {
    "lvdt_dropout": ("lvdt", "the voltage the signal drops to, V (default 0)"),
    "lvdt_stuck": ("lvdt", "unused: the channel keeps its next reading"),
    "lvdt_jump": ("lvdt", "the step added to the reading, cm of ξ (default 2)"),
    "lvdt_range": ("lvdt", "the voltage read, V (default: 1 cm of ξ beyond the longest length)"),
    "gyro_saturation": ("gyro", "the sign of the rail, +1 or -1 (default +1)"),
    "gyro_bias": ("gyro", "the bias step added to the rate, °/s (default 20)"),
    "nan": ("any", "unused: the channel reads NaN"),
}
_AXES = ("P", "Q", "R")

__all__ = ["SimulatorDriver", "FAULT_KINDS", "build_from_url"]


class SimulatorDriver(Driver):
    """The simulated platform as a :class:`~control_core.hardware.interface.Driver`.

    Parameters
    ----------
    cfg : the configuration (plant parameters in cfg.plant).
    plant : "realistic" (default) | "ideal", or a ready :class:`~control_core.hardware.sim.plant.Plant`.
    payload : the plant's payload (point masses in {P}); the loop's statics payload is separate.
    initial_pose : (6,) cm/rad; default the fully retracted [0, 0, 65, 0, 0, 0].
    seed : realistic plant's seed (default cfg.plant.seed).
    link_model : the realistic plant's hydraulics given explicitly (docs/SPEC.md section 12b).
    dt : control period, s (default 1 / cfg.control.rate_hz).
    """

    mode = "simulator"

    def __init__(self, cfg: Config, plant: str | Plant = "realistic", payload: Payload | None = None,
                 initial_pose: np.ndarray | None = None, seed: int | None = None, dt: float | None = None,
                 link_model=None):
        self.cfg = cfg
        if isinstance(plant, Plant):
            self.plant = plant
            if payload is not None:
                plant.set_payload(payload)
        else:
            self.plant = make_plant(plant, cfg, Payload() if payload is None else payload, initial_pose, seed=seed,
                                    link_model=link_model)
        self.dt = 1.0 / cfg.control.rate_hz if dt is None else float(dt)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"simulator control period dt must be a finite time > 0 s, got {dt!r}")
        self._u = np.zeros(6)
        self._lock = threading.Lock()         # the valve voltages (safe() never waits for the plant)
        self._plant_lock = threading.Lock()   # the plant: read() in the loop, recover() from a reset
        self._seq = 0
        self._faults: dict[tuple[str, int], tuple[str, float | None]] = {}
        self._stuck_at: dict[tuple[str, int], float] = {}
        self._rest_pose = self.plant.pose
        self._external: np.ndarray | None = None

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
            u = self._u if self._external is None else self._external
        with self._plant_lock:
            self.plant._advance(u, self.dt)     # u was validated by write() (or is the safe zero)
            lvdt, gyro = self.plant.sensors()
            pose = self.plant.pose
            if np.all(np.isfinite(pose)):
                self._rest_pose = pose
            t = self.plant.time
        if self._faults:
            lvdt, gyro = self._apply_faults(lvdt, gyro)
        self._seq += 1
        return SensorFrame(seq=self._seq, timestamp=t, lvdt_v=lvdt, gyro_v=gyro)

    # -- fault injection ---------------------------------------------------------------------------

    def inject(self, kind: str, link: int | str, value: float | None = None) -> None:
        """Corrupt one sensor channel of every frame from the next read() on (FAULT_KINDS).

        link : 1-6 for an LVDT kind (link i's LVDT); "P" | "Q" | "R" (or 1-3) for a gyro kind;
            either for "nan" (an int is an LVDT, a letter a gyro axis).
        value : see FAULT_KINDS (V, cm, °/s or a sign); None for the default.
        Raises ValueError naming what is wrong; nothing is injected then.
        """
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault kind must be one of {sorted(FAULT_KINDS)}, got {kind!r}")
        family = FAULT_KINDS[kind][0]
        if family == "any":
            family = "gyro" if isinstance(link, str) else "lvdt"
        if family == "lvdt":
            if isinstance(link, bool) or not isinstance(link, (int, np.integer)) or not 1 <= link <= 6:
                raise ValueError(f"{kind}: link must be an LVDT number 1-6, got {link!r}")
            channel = ("lvdt", int(link) - 1)
        else:
            if isinstance(link, str) and link.upper() in _AXES:
                index = _AXES.index(link.upper())
            elif not isinstance(link, bool) and isinstance(link, (int, np.integer)) and 1 <= link <= 3:
                index = int(link) - 1
            else:
                raise ValueError(f"{kind}: link must be a gyro axis P, Q, R (or 1-3), got {link!r}")
            channel = ("gyro", index)
        if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ValueError(f"{kind}: value must be a finite number, got {value!r}")
        with self._lock:
            self._faults[channel] = (kind, None if value is None else float(value))
            self._stuck_at.pop(channel, None)

    def external_command(self, u: np.ndarray | None) -> None:
        """Drive the valves with ``u`` (6,) V whatever the console writes, from the next read() on,
        until called with None: a command the console did not give (a foreign master on the I/O
        unit writing last, a valve stuck open, an amplifier offset). ValueError for a wrong shape
        or a value beyond ±u_max_v; nothing changes then."""
        if u is not None:
            arr = np.array(u, dtype=float)
            u_max = self.cfg.actuator.u_max_v
            if arr.shape != (6,) or not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > u_max):
                raise ValueError(f"an external command is 6 finite voltages within ±{u_max:g} V, got {u!r}")
            u = arr
        with self._lock:
            self._external = u

    def clear_faults(self) -> None:
        """Remove every injected fault (the sensors read true again from the next read() on)."""
        with self._lock:
            self._faults.clear()
            self._stuck_at.clear()

    @property
    def faults(self) -> dict[str, tuple[str, float | None]]:
        """The injected faults: {"lvdt3" | "gyroQ": (kind, value)}."""
        with self._lock:
            return {(f"lvdt{i + 1}" if fam == "lvdt" else f"gyro{_AXES[i]}"): v for (fam, i), v in self._faults.items()}

    def _apply_faults(self, lvdt: np.ndarray, gyro: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.cfg
        lvdt, gyro = lvdt.copy(), gyro.copy()
        with self._lock:
            faults = list(self._faults.items())
        for (family, i), (kind, value) in faults:
            arr = lvdt if family == "lvdt" else gyro
            if kind == "nan":
                arr[i] = math.nan
            elif kind == "lvdt_dropout":
                arr[i] = 0.0 if value is None else value
            elif kind == "lvdt_stuck":
                arr[i] = self._stuck_at.setdefault((family, i), float(arr[i]))
            elif kind == "lvdt_jump":
                arr[i] += (2.0 if value is None else value) * cfg.sensors.lvdt_v_per_cm
            elif kind == "lvdt_range":
                beyond = cfg.links.max_length_cm - cfg.links.retracted_length_cm + 1.0
                arr[i] = beyond * cfg.sensors.lvdt_v_per_cm if value is None else value
            elif kind == "gyro_saturation":
                arr[i] = math.copysign(cfg.sensors.gyro_full_scale_v, 1.0 if value is None else value)
            elif kind == "gyro_bias":
                dps = 20.0 if value is None else value
                arr[i] += dps * cfg.sensors.gyro_full_scale_v / cfg.sensors.gyro_full_scale_dps
        return lvdt, gyro

    # -- recovery ------------------------------------------------------------------------------------

    def recover(self) -> None:
        """Before the loop leaves a halt: a plant whose state is no longer finite (after an internal
        error) is put back at rest at its last finite pose (else fully retracted), valves closed.

        Raises RuntimeError saying why and what to do when the plant cannot be brought back (its
        forces stay non-finite at rest: the payload is not physical).
        """
        self.safe()
        with self._plant_lock:
            plant = self.plant
            if plant.is_finite():
                return
            for pose in (self._rest_pose, DEFAULT_INITIAL_POSE):
                try:
                    plant.reset_at_rest(pose)
                except ControlCoreError:
                    continue
                if plant.is_finite():
                    return
            raise RuntimeError("the simulated plant's state is not finite even at rest with its payload "
                               f"({plant.payload.weight:g} kgf in all): put a physical payload in force "
                               "(PUT /api/payload), then reset")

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


def build_from_url(u, cfg: Config, *, payload=None, initial_pose=None) -> SimulatorDriver:
    """The driver of a parsed ``sim:PLANT[?seed=N]`` URL (the registry's builder): the plant
    kind, its own payload and start pose (6,) cm/rad, the realistic plant's seed.
    ``sim:calibrated?file=FILE``: the realistic plant with the link model of the calibration
    document in FILE (docs/SPEC.md section 12b) and no spread; the sensors as ``[plant]``."""
    if u.target == "calibrated":
        from ...calibration.use import read_document

        model = read_document(u.params["file"], cfg.actuator).model(cfg.actuator)
        return SimulatorDriver(cfg, plant="realistic", payload=payload, initial_pose=initial_pose,
                               seed=u.params.get("seed"), link_model=model)
    return SimulatorDriver(cfg, plant=u.target, payload=payload, initial_pose=initial_pose,
                           seed=u.params.get("seed"))
