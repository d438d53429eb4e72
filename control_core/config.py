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
    stall_periods: float = Field(
        2.0, ge=1.0, le=50.0, allow_inf_nan=False,
        description="a cycle that starts more than this many control periods late is a stall: a fault "
                    "during a run (halt), counted otherwise, periods")
    lvdt_jump_factor: float = Field(
        1.5, ge=1.0, le=10.0, allow_inf_nan=False,
        description="an LVDT whose reading changes in one cycle by more than this factor times the "
                    "fastest link speed the valves allow (plus sensor_range_margin_cm) has jumped: a "
                    "fault, dimensionless")
    gyro_step_dps: float = Field(
        10.0, gt=0, allow_inf_nan=False,
        description="while the valves are driven, a gyro whose rate changes by more than this in one "
                    "cycle has jumped (a bias jump or a sensor fault): a fault, deg/s per cycle")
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


class Config(_Frozen):
    geometry: GeometryConfig = GeometryConfig()
    weights: WeightsConfig = WeightsConfig()
    links: LinksConfig = LinksConfig()
    actuator: ActuatorConfig = ActuatorConfig()
    sensors: SensorsConfig = SensorsConfig()
    control: ControlConfig = ControlConfig()
    safety: SafetyConfig = SafetyConfig()
    plant: PlantConfig = PlantConfig()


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
