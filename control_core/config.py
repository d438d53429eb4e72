"""Validated configuration: Table 1 of the paper plus controller, safety and plant settings.

Loaded from ``config/platform.toml`` into immutable pydantic models. An impossible value is
refused with :class:`~control_core.errors.ConfigError` naming the field and its unit.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import ConfigError

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parent.parent / "config" / "platform.toml"


class _Frozen(BaseModel):
    # allow_inf_nan=False: an infinite radius or pressure passes a "> 0" bound but is impossible.
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class GeometryConfig(_Frozen):
    base_radius_cm: float = Field(84.0, gt=0, description="R_B, base joint circle radius, cm")
    platform_radius_cm: float = Field(56.0, gt=0, description="R_P, platform joint circle radius, cm")
    theta_b_rad: float = Field(2 * math.pi / 9, gt=0, lt=2 * math.pi / 3,
                               description="θ_B, angle between B1 and B2, rad, in (0, 2π/3)")
    theta_p_rad: float = Field(4 * math.pi / 9, gt=0, lt=2 * math.pi / 3,
                               description="θ_P, angle between P1 and P2, rad, in (0, 2π/3)")


class WeightsConfig(_Frozen):
    platform_kgf: float = Field(150.0, gt=0, description="w_P, weight of the bare upper platform, kgf")
    link_kgf: float = Field(25.0, ge=0, description="w_i, weight of each link, kgf")


class LinksConfig(_Frozen):
    min_length_cm: float = Field(74.68, gt=0, description="shortest link length, cm")
    max_length_cm: float = Field(124.68, gt=0, description="longest link length, cm")
    length_tolerance_cm: float = Field(0.01, ge=0, lt=1.0,
                                       description="tolerance of the length-range check, cm")
    retracted_length_cm: float = Field(74.68, gt=0,
                                       description="length at ξ_i = 0 (fully retracted), cm")

    @model_validator(mode="after")
    def _range(self) -> "LinksConfig":
        if self.min_length_cm >= self.max_length_cm:
            raise ValueError(
                f"links.min_length_cm ({self.min_length_cm} cm) must be below "
                f"links.max_length_cm ({self.max_length_cm} cm)")
        return self


class ActuatorConfig(_Frozen):
    a1_cm2: float = Field(19.635, gt=0, description="a_1, piston head-side area, cm²")
    a2_cm2: float = Field(12.584, gt=0, description="a_2, piston rod-side area, cm²")
    c_w: float = Field(25.0, gt=0, description="c_w, valve constant, cm⁴ s⁻¹ V⁻¹ kgf^-½")
    p_s_kgf_cm2: float = Field(12.0, gt=0, description="p_s, supply pressure, kgf/cm²")
    u_max_v: float = Field(10.0, gt=0, description="valve amplifier input range ±u_max_v, V")

    @property
    def push_capacity(self) -> float:
        """p_s·a_1, kgf (235.62 with Table 1)."""
        return self.p_s_kgf_cm2 * self.a1_cm2

    @property
    def pull_capacity(self) -> float:
        """p_s·a_2, kgf (151.01 with Table 1)."""
        return self.p_s_kgf_cm2 * self.a2_cm2

    @property
    def area_factor(self) -> float:
        """sqrt(a_1³ + a_2³), cm³ (the denominator of (43)/(44))."""
        return math.sqrt(self.a1_cm2 ** 3 + self.a2_cm2 ** 3)


class SensorsConfig(_Frozen):
    lvdt_v_per_cm: float = Field(0.2, gt=0, description="LVDT scale, V per cm of ξ_i")
    gyro_full_scale_v: float = Field(2.5, gt=0, description="gyro output at full scale, V")
    gyro_full_scale_dps: float = Field(50.0, gt=0, description="gyro full-scale rate, °/s")


class ControlConfig(_Frozen):
    rate_hz: float = Field(100.0, gt=0, le=5000, description="control loop rate, Hz")
    k_star: float = Field(1.8, gt=0, description="constant gain k*, V/cm")
    initial_test_s: float = Field(2.0, ge=0, description="gyro bias averaging at rest, s")
    homing_speed_cm_s: float = Field(3.0, gt=0, description="peak link speed while homing, cm/s")
    homing_min_s: float = Field(1.0, ge=0, description="shortest homing move, s")
    orientation_source: Literal["gyro", "fk", "fusion"] = Field(
        "gyro", description="on-line orientation: gyro integration (37), full FK, or a fusion")
    fusion_gain: float = Field(0.02, ge=0, le=1, description="complementary filter weight per cycle")


class SafetyConfig(_Frozen):
    cond_halt: float = Field(1000.0, gt=1, description="halt threshold on cond(D), dimensionless")
    cond_rate_warn: float = Field(500.0, gt=0, description="warning rate of cond(D), 1/s")
    speed_margin: float = Field(1.0, gt=0, le=1, description="fraction of valve speed a trajectory may use")
    stuck_sensor_cycles: int = Field(25, ge=0, description="cycles of bit-identical LVDT while driven; 0 = off")
    stuck_sensor_min_v: float = Field(1.0, ge=0, description="valve voltage above which a link must move, V")
    max_lost_frames: int = Field(3, ge=1, description="consecutive lost I/O frames before a halt")
    sensor_range_margin_cm: float = Field(
        0.1, ge=0, allow_inf_nan=False,
        description="on-line: a measured length may pass its range by this much (LVDT noise and ADC "
                    "counts at an end stop) before it is a fault, cm")


class PlantConfig(_Frozen):
    internal_step_s: float = Field(0.0005, gt=0, le=0.01, description="integration step, s")
    coulomb_friction_kgf: float = Field(5.0, ge=0, description="Coulomb friction per cylinder, kgf")
    viscous_friction_kgf_s_cm: float = Field(0.5, ge=0, description="viscous friction, kgf per cm/s")
    spread_pct: float = Field(5.0, ge=0, lt=50, description="per-link parameter spread, %")
    valve_lag_s: float = Field(0.01, ge=0, description="valve spool lag, s")
    lvdt_noise_v: float = Field(0.002, ge=0, description="LVDT white noise, V RMS")
    adc_bits: int = Field(12, ge=4, le=24, description="ADC resolution, bits")
    adc_range_v: float = Field(10.0, gt=0, description="ADC input range ±, V")
    gyro_noise_dps_rthz: float = Field(0.01, ge=0, description="gyro white noise, °/s/√Hz")
    gyro_bias_cold_dps: float = Field(0.2, description="gyro bias at a cold start, °/s")
    gyro_bias_warm_dps: float = Field(0.05, description="gyro bias when warm, °/s")
    gyro_bias_tau_s: float = Field(120.0, gt=0, description="warm-up time constant, s")
    gyro_bias_walk_dps_rts: float = Field(0.001, ge=0, description="bias random walk, °/s/√s")
    seed: int = Field(1, description="random seed of the realistic plant")
    platform_inertia_xy_factor: float = Field(
        0.25, gt=0, description="platform inertia about its x, y axes as a fraction of m·R_P², "
                                "dimensionless (0.25: uniform disc; assumption)")
    platform_inertia_z_factor: float = Field(
        0.5, gt=0, description="platform inertia about its z axis as a fraction of m·R_P², "
                               "dimensionless (0.5: uniform disc; assumption)")


#: Volts per count of a signed 16-bit ±10 V channel: raw × 10 / 32767.
MODBUS_V_PER_COUNT = 10.0 / 32767.0
#: Registers one Modbus request may read (function 4) or write (function 16).
MODBUS_MAX_READ = 125
MODBUS_MAX_WRITE = 123


def _addresses(values: tuple[int, ...], n: int, name: str) -> None:
    if len(values) != n:
        raise ValueError(f"hardware.modbus.{name}: expected {n} register addresses, got {len(values)}")
    for i, a in enumerate(values):
        if not 0 <= a <= 65535:
            raise ValueError(f"hardware.modbus.{name}[{i}] = {a}: a register address is in 0..65535")


def _channels(values: tuple[float, ...], n: int, name: str, nonzero: bool) -> None:
    if len(values) != n:
        raise ValueError(f"hardware.modbus.{name}: expected {n} values (one per channel), got {len(values)}")
    for i, v in enumerate(values):
        if nonzero and v == 0:
            raise ValueError(f"hardware.modbus.{name}[{i}] = 0 V per count: a scale must not be zero")


def _block(named: dict[str, int], limit: int, kind: str) -> None:
    seen: dict[int, str] = {}
    for name, a in named.items():
        if a in seen:
            raise ValueError(f"hardware.modbus: {kind} register {a} is used twice ({seen[a]} and {name})")
        seen[a] = name
    span = max(seen) - min(seen) + 1
    if span > limit:
        raise ValueError(f"hardware.modbus: the {kind} registers span {min(seen)}..{max(seen)} ({span} registers); "
                         f"one request carries at most {limit}")


class ModbusConfig(_Frozen):
    """The register map and link settings of a Modbus TCP I/O unit (docs/PROTOCOL.md, Modbus).

    Analog values are signed 16-bit registers: volts = raw × scale + offset per channel.
    """

    unit_id: int = Field(1, ge=0, le=255, description="Modbus unit identifier (a URL's ?unit= wins)")
    timeout_ms: float = Field(10.0, gt=0, le=1000, description="longest wait for the answer to one request, ms")
    watchdog_ms: float = Field(50.0, gt=0, le=10000,
                               description="the unit zeroes and disables the valves this long after the "
                                           "heartbeat register stops changing, ms")
    heartbeat_max_lag: int = Field(0, ge=0, le=100,
                                   description="writes the unit's heartbeat echo may lag behind the last "
                                               "heartbeat written before it is stale (0: it must be the last)")
    reconnect_interval_s: float = Field(1.0, gt=0, le=60,
                                        description="shortest time between two reconnection attempts while the "
                                                    "valves are commanded off, s")
    lvdt_registers: tuple[int, ...] = Field((0, 1, 2, 3, 4, 5), description="input registers of LVDT 1-6")
    gyro_registers: tuple[int, ...] = Field((6, 7, 8), description="input registers of gyros P, Q, R")
    status_register: int = Field(9, ge=0, le=65535,
                                 description="input register of the status bits (bit 0: watchdog tripped, "
                                             "bit 1: valves enabled)")
    heartbeat_echo_register: int = Field(10, ge=0, le=65535,
                                         description="input register of the heartbeat the unit last received")
    valve_registers: tuple[int, ...] = Field((0, 1, 2, 3, 4, 5), description="holding registers of valves 1-6")
    enable_register: int = Field(6, ge=0, le=65535, description="holding register of the enable (1 = valves enabled)")
    heartbeat_register: int = Field(7, ge=0, le=65535,
                                    description="holding register of the heartbeat (+1 every cycle)")
    lvdt_scale_v: tuple[float, ...] = Field((MODBUS_V_PER_COUNT,) * 6, description="LVDT 1-6, V per count")
    lvdt_offset_v: tuple[float, ...] = Field((0.0,) * 6, description="LVDT 1-6, V at raw 0")
    gyro_scale_v: tuple[float, ...] = Field((MODBUS_V_PER_COUNT,) * 3, description="gyros P, Q, R, V per count")
    gyro_offset_v: tuple[float, ...] = Field((0.0,) * 3, description="gyros P, Q, R, V at raw 0")
    valve_scale_v: tuple[float, ...] = Field((MODBUS_V_PER_COUNT,) * 6, description="valves 1-6, V per count")
    valve_offset_v: tuple[float, ...] = Field((0.0,) * 6, description="valves 1-6, V at raw 0")
    lvdt_range_v: tuple[float, float] = Field((-10.0, 10.0),
                                              description="an LVDT reading outside [min, max] V is a fault")
    gyro_range_v: tuple[float, float] = Field((-10.0, 10.0),
                                              description="a gyro reading outside [min, max] V is a fault")

    @model_validator(mode="after")
    def _map(self) -> "ModbusConfig":
        _addresses(self.lvdt_registers, 6, "lvdt_registers")
        _addresses(self.gyro_registers, 3, "gyro_registers")
        _addresses(self.valve_registers, 6, "valve_registers")
        for name, n in (("lvdt", 6), ("gyro", 3), ("valve", 6)):
            _channels(getattr(self, f"{name}_scale_v"), n, f"{name}_scale_v", True)
            _channels(getattr(self, f"{name}_offset_v"), n, f"{name}_offset_v", False)
        for name in ("lvdt_range_v", "gyro_range_v"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"hardware.modbus.{name} = [{lo}, {hi}] V: min must be below max")
        inputs = {f"lvdt_registers[{i}]": a for i, a in enumerate(self.lvdt_registers)}
        inputs.update({f"gyro_registers[{i}]": a for i, a in enumerate(self.gyro_registers)})
        inputs.update(status_register=self.status_register, heartbeat_echo_register=self.heartbeat_echo_register)
        _block(inputs, MODBUS_MAX_READ, "input")
        holding = {f"valve_registers[{i}]": a for i, a in enumerate(self.valve_registers)}
        holding.update(enable_register=self.enable_register, heartbeat_register=self.heartbeat_register)
        _block(holding, MODBUS_MAX_WRITE, "holding")
        return self


class HardwareConfig(_Frozen):
    modbus: ModbusConfig = Field(ModbusConfig(), description="Modbus TCP I/O unit: register map (addresses), "
                                                              "scaling (V per count, V), timeout and watchdog (ms)")


class Config(_Frozen):
    geometry: GeometryConfig = GeometryConfig()
    weights: WeightsConfig = WeightsConfig()
    links: LinksConfig = LinksConfig()
    actuator: ActuatorConfig = ActuatorConfig()
    sensors: SensorsConfig = SensorsConfig()
    control: ControlConfig = ControlConfig()
    safety: SafetyConfig = SafetyConfig()
    plant: PlantConfig = PlantConfig()
    hardware: HardwareConfig = Field(HardwareConfig(), description="hardware drivers' settings (Modbus TCP "
                                                                   "register map and scaling: addresses, V, ms)")

    @model_validator(mode="after")
    def _modbus_valve_range(self) -> "Config":
        # Every valve voltage the loop may command (±u_max_v) must fit a signed 16-bit register.
        mb = self.hardware.modbus
        u = self.actuator.u_max_v
        for i, (scale, offset) in enumerate(zip(mb.valve_scale_v, mb.valve_offset_v)):
            for v in (-u, u):
                raw = (v - offset) / scale
                if not -32768 <= round(raw) <= 32767:
                    raise ValueError(f"hardware.modbus valve {i + 1}: {v:+g} V (actuator.u_max_v) is raw "
                                     f"{raw:.0f} with valve_scale_v {scale:g} and valve_offset_v {offset:g} V, "
                                     f"outside the signed 16-bit range -32768..32767")
        return self


def _field_description(loc: tuple) -> str | None:
    model: Any = Config
    info = None
    for name in loc:
        fields = getattr(model, "model_fields", None)
        if not fields or name not in fields:
            return None
        info = fields[name]
        model = info.annotation
    return info.description if info is not None else None


def _describe(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        desc = _field_description(tuple(err["loc"]))
        what = f" [{desc}]" if desc else ""
        parts.append(f"{loc}{what}: {err['msg']} (got {err.get('input')!r})")
    return "; ".join(parts)


def config_from_dict(data: dict[str, Any]) -> Config:
    """Validate a configuration mapping; raises ConfigError naming the field and unit."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"invalid configuration: {_describe(exc)}") from None


def load_config(path: str | Path | None = None) -> Config:
    """Load and validate a TOML configuration file (default: ``config/platform.toml``)."""
    p = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"configuration file not found: {p}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"configuration file {p} is not valid TOML: {exc}") from None
    return config_from_dict(data)
