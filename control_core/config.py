"""Validated configuration: Table 1 of the paper plus controller, safety and plant settings.

Loaded from ``config/platform.toml`` into immutable pydantic models. An impossible value is
refused with :class:`~control_core.errors.ConfigError` naming the field and its unit.
"""
from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, model_validator

from .config_base import Frozen as _Frozen
from .config_hardware import (MODBUS_MAX_READ, MODBUS_MAX_WRITE, MODBUS_V_PER_COUNT, HardwareConfig,  # noqa: F401
                              ModbusConfig, UdpLinkConfig)
from .config_limits import ControllerLimits, LimitsConfig, PayloadLimits, ThresholdLimits, TrajectoryLimits  # noqa: F401
from .errors import ConfigError


def _default_config_path() -> Path:
    """``config/platform.toml`` of the repository checkout, else the copy shipped in the wheel."""
    checkout = Path(__file__).resolve().parent.parent / "config" / "platform.toml"
    if checkout.is_file():
        return checkout
    return Path(str(resources.files("control_core") / "_config" / "platform.toml"))


DEFAULT_CONFIG_PATH = _default_config_path()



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
    homing_min_s: float = Field(1.0, ge=0, description="shortest homing move (the generator's [motion] limits set its speed), s")
    orientation_source: Literal["gyro", "fk", "fusion"] = Field(
        "gyro", description="on-line orientation: gyro integration (37), full FK, or a fusion")
    fusion_gain: float = Field(0.02, ge=0, le=1, description="complementary filter weight per cycle")


#: Rules once counted in control cycles, now set in seconds: (old name, new name, how to convert).
_RENAMED_SAFETY = (("stuck_sensor_cycles", "stuck_sensor_s", "cycles / rate_hz; 25 at 100 Hz = 0.25 s"),
                   ("max_lost_frames", "lost_frames_s", "frames / rate_hz; 3 at 100 Hz = 0.03 s"),
                   ("stall_periods", "stall_s", "periods / rate_hz; 2 at 100 Hz = 0.02 s"))


class SafetyConfig(_Frozen):
    cond_halt: float = Field(1000.0, gt=1, description="halt threshold on cond(D), dimensionless")
    cond_rate_warn: float = Field(500.0, gt=0, description="warning rate of cond(D), 1/s")
    speed_margin: float = Field(1.0, gt=0, le=1, description="fraction of valve speed a trajectory may use")
    stuck_sensor_s: float = Field(
        0.25, ge=0, le=10.0, description="time an LVDT may read bit-identical while its valve is driven before "
                                         "it is a stuck-sensor fault, s; 0 = off")
    stuck_sensor_min_v: float = Field(1.0, ge=0, description="valve voltage above which a link must move, V")
    lost_frames_s: float = Field(
        0.03, gt=0, le=1.0, description="I/O frames lost in a row for this long (at least one frame) halt, s")
    stall_s: float = Field(
        0.02, gt=0, le=1.0,
        description="a cycle that starts more than this late is a stall: a fault during a run (halt), "
                    "counted otherwise, s (at least one control period)")
    lvdt_jump_factor: float = Field(
        1.5, ge=1.0, le=10.0,
        description="an LVDT whose reading changes in one cycle by more than this factor times the "
                    "fastest link speed the valves allow (plus sensor_range_margin_cm) has jumped: a "
                    "fault, dimensionless")
    gyro_step_dps: float = Field(
        10.0, gt=0,
        description="while the valves are driven, a gyro whose rate changes by more than this in one "
                    "cycle has jumped (a bias jump or a sensor fault): a fault, deg/s per cycle")
    sensor_range_margin_cm: float = Field(
        0.1, ge=0,
        description="on-line: a measured length may pass its range by this much (LVDT noise and ADC "
                    "counts at an end stop) before it is a fault, cm")
    standstill_tolerance_cm: float = Field(
        0.3, gt=0, le=5.0,
        description="while the console commands zero (idle, initial test, done, parked, halted) or holds: a "
                    "link that moves more than this within standstill_window_s is moving on a command the "
                    "console did not give (a foreign master, a valve fault): a halt (a warning and the halt "
                    "reason while already halted), cm. Above the LVDT noise and ADC counts")
    standstill_window_s: float = Field(
        1.0, gt=0, le=60.0,
        description="the window of standstill_tolerance_cm: motion slower than tolerance / window is left "
                    "to standstill_drift_cm, s")
    standstill_drift_cm: float = Field(
        2.0, gt=0, le=20.0,
        description="while the console commands zero or holds: a link further than this from where it "
                    "stood still (however slowly it got there) is a halt too, cm")
    standstill_settle_s: float = Field(
        0.3, ge=0, le=10.0,
        description="after a commanded motion ends (a halt, a park, a run's end, a hold), the platform "
                    "settles this long before where it stands becomes the reference, s")

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data):
        if isinstance(data, dict):
            for old, new, unit in _RENAMED_SAFETY:
                if old in data:
                    raise ValueError(f"safety.{old} is no longer read: the rule is set in seconds by "
                                     f"safety.{new} ({unit}), so it keeps its meaning at any control rate")
        return data


#: A [plant] value per link: one number for all six links, or an array of six.
PerLink = float | tuple[float, ...]

#: The [plant] values per link: (key, lower bound, strict, unit).
_PER_LINK_PLANT = (("c_w_push", 0.0, True, "cm^4 s^-1 V^-1 kgf^-1/2"), ("c_w_pull", 0.0, True, "cm^4 s^-1 V^-1 kgf^-1/2"),
                   ("coulomb_friction_kgf", 0.0, False, "kgf"), ("viscous_friction_kgf_s_cm", 0.0, False, "kgf per cm/s"),
                   ("deadband_v", 0.0, False, "V"), ("null_offset_v", -math.inf, False, "V"))


class PlantConfig(_Frozen):
    """The realistic simulator's assumptions (docs/SPEC.md sections 12 and 12b). The link model's
    values are per link (one number or six); the seeded spread applies to the valve constants and
    the friction."""

    internal_step_s: float = Field(0.0005, gt=0, le=0.01, description="integration step, s")
    c_w_push: PerLink | None = Field(
        None, description="valve constant when extending, per link, cm^4 s^-1 V^-1 kgf^-1/2 (default: actuator.c_w)")
    c_w_pull: PerLink | None = Field(
        None, description="valve constant when retracting, per link, cm^4 s^-1 V^-1 kgf^-1/2 (default: actuator.c_w)")
    coulomb_friction_kgf: PerLink = Field(5.0, description="Coulomb friction per cylinder, kgf")
    viscous_friction_kgf_s_cm: PerLink = Field(0.5, description="viscous friction, kgf per cm/s")
    deadband_v: PerLink = Field(0.0, description="symmetric valve deadband per link, V")
    null_offset_v: PerLink = Field(0.0, description="valve null offset per link, V")
    p_s_kgf_cm2: float | None = Field(
        None, gt=0, description="effective supply pressure, kgf/cm² (default: actuator.p_s_kgf_cm2)")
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

    @model_validator(mode="after")
    def _per_link(self) -> "PlantConfig":
        for key, lower, strict, unit in _PER_LINK_PLANT:
            value = getattr(self, key)
            if value is None:
                continue
            values = (value,) if isinstance(value, (int, float)) else value
            if isinstance(value, tuple) and len(values) != 6:
                raise ValueError(f"plant.{key} must be one number or an array of six (one per link), "
                                 f"got {len(values)} values")
            for i, v in enumerate(values):
                if not math.isfinite(v) or (v <= lower if strict else v < lower):
                    where = "" if len(values) == 1 else f" (link {i + 1})"
                    raise ValueError(f"plant.{key}{where} = {v!r} {unit} must be a finite number "
                                     f"{'>' if strict else '>='} {lower:g}")
        return self

    def _six(self, key: str, default: float) -> tuple[float, ...]:
        value = getattr(self, key)
        if value is None:
            value = default
        return (float(value),) * 6 if isinstance(value, (int, float)) else tuple(float(v) for v in value)

    def per_link(self, key: str, default: float = 0.0) -> tuple[float, ...]:
        """The six links' values of a per-link key (its default when unset)."""
        if key not in {k for k, *_ in _PER_LINK_PLANT}:
            raise KeyError(f"plant.{key} is not a per-link value")
        return self._six(key, default)


def _six(name: str, v: tuple, positive: bool = True) -> tuple:
    if len(v) != 6:
        raise ValueError(f"{name} needs 6 values (x, y, z, alpha, beta, gamma), got {len(v)}")
    if positive and any(not x > 0 for x in v):
        raise ValueError(f"{name} must be > 0 for every DOF, got {list(v)}")
    return v


class MotionConfig(_Frozen):
    """The online motion generator (park, engage, move, homing, streaming) and its envelope."""

    park_pose: tuple[float, ...] = Field(
        (0.0, 0.0, 65.0, 0.0, 0.0, 0.0),
        description="park pose [x, y, z cm, alpha, beta, gamma deg]; default fully retracted")
    neutral_pose: tuple[float, ...] = Field(
        (0.0, 0.0, 92.65, 0.0, 0.0, 0.0),
        description="neutral pose of engage [x, y, z cm, alpha, beta, gamma deg]; default mid-stroke")
    park_approach_cm: float = Field(
        3.0, ge=0, le=20, description="parking goes level to this height above the park pose first, then down, cm")
    max_velocity: tuple[float, ...] = Field(
        (10.0, 10.0, 10.0, 15.0, 15.0, 15.0), description="per-DOF velocity limit, cm/s and deg/s")
    max_acceleration: tuple[float, ...] = Field(
        (25.0, 25.0, 25.0, 40.0, 40.0, 40.0), description="per-DOF acceleration limit, cm/s² and deg/s²")
    max_jerk: tuple[float, ...] = Field(
        (100.0, 100.0, 100.0, 160.0, 160.0, 160.0), description="per-DOF jerk limit, cm/s³ and deg/s³")
    homing_speed_scale: float = Field(
        0.5, gt=0, le=1, description="a run's homing uses this fraction of the velocity limits (acceleration "
                                     "and jerk scale with its square and cube), dimensionless")
    envelope_length_margin_cm: float = Field(
        0.3, ge=0, lt=10, description="on-line envelope: links kept this far inside their stroke, cm")
    envelope_load_margin_kgf: float = Field(
        5.0, ge=0, description="on-line envelope: smallest load margin (43)/(44) a target may leave, kgf")
    stream_cond_limit: float = Field(
        800.0, gt=1, description="on-line envelope: cond(D) limit of generated poses (under cond_halt)")
    stream_cond_margin: float = Field(
        0.2, gt=0, lt=1,
        description="on-line envelope: its cond(D) limit stays this fraction of the halt threshold in force "
                    "below it, whatever the threshold is set to: limit = min(stream_cond_limit, "
                    "(1 - stream_cond_margin) × cond_halt), dimensionless")
    stream_timeout_ms: float = Field(200.0, gt=0, description="no stream target for this long: hold, ms")
    stream_park_s: float = Field(5.0, gt=0, description="no stream target for this long: park, s")
    settle_tolerance_cm: float = Field(
        0.1, gt=0, description="a move is over when every link is within this of its target length, cm")

    @model_validator(mode="after")
    def _shapes(self) -> "MotionConfig":
        _six("motion.park_pose", self.park_pose, positive=False)
        _six("motion.neutral_pose", self.neutral_pose, positive=False)
        _six("motion.max_velocity", self.max_velocity)
        _six("motion.max_acceleration", self.max_acceleration)
        _six("motion.max_jerk", self.max_jerk)
        if self.stream_park_s * 1000 <= self.stream_timeout_ms:
            raise ValueError(f"motion.stream_park_s ({self.stream_park_s} s) must be longer than "
                             f"motion.stream_timeout_ms ({self.stream_timeout_ms} ms)")
        return self


class StreamConfig(_Frozen):
    """Text format of streamed targets over UDP (one datagram per pose): value = raw × scale + offset."""

    fields: tuple[str, ...] = Field(("x", "y", "z", "alpha", "beta", "gamma"),
                                    description="field order in a datagram; '-' for a field to ignore")
    separator: str = Field(",", min_length=1, max_length=4, description="field separator (ASCII)")
    scale: tuple[float, ...] = Field((1.0,) * 6, description="per pose field (x..gamma), to cm and degrees")
    offset: tuple[float, ...] = Field((0.0,) * 6, description="per pose field (x..gamma), cm and degrees")

    @model_validator(mode="after")
    def _valid(self) -> "StreamConfig":
        from .planning.stream_format import StreamFormat, StreamFormatError
        try:
            StreamFormat(self.fields, self.separator, self.scale, self.offset)
        except StreamFormatError as exc:
            raise ValueError(str(exc)) from None
        return self
class LogsConfig(_Frozen):
    """The per-cycle logs the server keeps (docs/API.md, Sessions)."""

    session_max_mb: float = Field(50.0, gt=0.0, le=100000.0,
                                  description="bound of one session's log, MB (10^6 bytes): past it the "
                                              "session's later cycles are not logged, with a journal warning")


class Config(_Frozen):
    geometry: GeometryConfig = GeometryConfig()
    weights: WeightsConfig = WeightsConfig()
    links: LinksConfig = LinksConfig()
    actuator: ActuatorConfig = ActuatorConfig()
    sensors: SensorsConfig = SensorsConfig()
    control: ControlConfig = ControlConfig()
    safety: SafetyConfig = SafetyConfig()
    plant: PlantConfig = PlantConfig()
    motion: MotionConfig = MotionConfig()
    stream: StreamConfig = StreamConfig()
    logs: LogsConfig = Field(LogsConfig(), description="the per-cycle logs of the operating modes' sessions")
    hardware: HardwareConfig = Field(HardwareConfig(), description="the links to the platform's I/O unit")
    limits: LimitsConfig = LimitsConfig()

    @model_validator(mode="after")
    def _seconds_at_rate(self) -> "Config":
        """Rules set in seconds must span at least one control period at control.rate_hz."""
        dt = 1.0 / self.control.rate_hz
        s = self.safety
        for name, value, allow_zero in (("stall_s", s.stall_s, False), ("lost_frames_s", s.lost_frames_s, False),
                                        ("stuck_sensor_s", s.stuck_sensor_s, True),
                                        ("standstill_window_s", s.standstill_window_s, False),
                                        ("standstill_settle_s", s.standstill_settle_s, True)):
            if allow_zero and value == 0:
                continue
            if value < dt * (1 - 1e-9):
                raise ValueError(f"safety.{name} ({value:g} s) must be at least one control period "
                                 f"({dt:g} s at {self.control.rate_hz:g} Hz)" + (" or 0 (off)" if allow_zero else ""))
        return self

    def envelope_cond_limit(self, cond_halt: float | None = None) -> float:
        """The on-line envelope's cond(D) limit under the halt threshold ``cond_halt`` (default
        ``safety.cond_halt``): min(stream_cond_limit, (1 − stream_cond_margin) × cond_halt),
        dimensionless. A threshold lowered at run time lowers the envelope with it."""
        halt = self.safety.cond_halt if cond_halt is None else float(cond_halt)
        return min(self.motion.stream_cond_limit, (1.0 - self.motion.stream_cond_margin) * halt)

    @model_validator(mode="after")
    def _standstill_above_noise(self) -> "Config":
        """The standstill rule's tolerance must stand above the LVDT's resolution and the drift
        limit above the tolerance, or the rule would halt on noise."""
        s = self.safety
        count_cm = 2 * self.plant.adc_range_v / 2 ** self.plant.adc_bits / self.sensors.lvdt_v_per_cm
        floor = 4 * max(count_cm, s.sensor_range_margin_cm / 2)
        if s.standstill_tolerance_cm < floor:
            raise ValueError(f"safety.standstill_tolerance_cm ({s.standstill_tolerance_cm:g} cm) must be at least "
                             f"{floor:.3g} cm: four ADC counts of the LVDTs ({count_cm:.3g} cm each) and twice "
                             f"safety.sensor_range_margin_cm, above the noise")
        if s.standstill_drift_cm <= s.standstill_tolerance_cm:
            raise ValueError(f"safety.standstill_drift_cm ({s.standstill_drift_cm:g} cm) must be above "
                             f"safety.standstill_tolerance_cm ({s.standstill_tolerance_cm:g} cm)")
        return self

    @model_validator(mode="after")
    def _plant_deadband_in_range(self) -> "Config":
        db = self.plant.per_link("deadband_v")
        if max(db) >= self.actuator.u_max_v:
            i = db.index(max(db))
            raise ValueError(f"plant.deadband_v (link {i + 1}) = {db[i]:g} V must be below the valve range "
                             f"actuator.u_max_v ({self.actuator.u_max_v:g} V)")
        return self

    @model_validator(mode="after")
    def _stream_under_halt(self) -> "Config":
        if self.motion.stream_cond_limit >= self.safety.cond_halt:
            raise ValueError(f"motion.stream_cond_limit ({self.motion.stream_cond_limit:g}) must be below "
                             f"safety.cond_halt ({self.safety.cond_halt:g})")
        return self

    @model_validator(mode="after")
    def _consistent(self) -> "Config":
        th = self.limits.thresholds
        if not th.cond_halt_min <= self.safety.cond_halt <= th.cond_halt_max:
            raise ValueError(f"safety.cond_halt ({self.safety.cond_halt}) must be within limits.thresholds "
                             f"[{th.cond_halt_min}, {th.cond_halt_max}] (dimensionless)")
        if not th.cond_rate_warn_min <= self.safety.cond_rate_warn <= th.cond_rate_warn_max:
            raise ValueError(f"safety.cond_rate_warn ({self.safety.cond_rate_warn} 1/s) must be within "
                             f"limits.thresholds [{th.cond_rate_warn_min}, {th.cond_rate_warn_max}] 1/s")
        ctl = self.limits.controller
        if not ctl.tau_min_s * self.control.rate_hz >= 3.0:
            raise ValueError(f"limits.controller.tau_min_s ({ctl.tau_min_s} s) must be at least 3 control periods "
                             f"({3.0 / self.control.rate_hz:g} s at {self.control.rate_hz:g} Hz)")
        if not ctl.tau_min_s >= 2.0 * self.plant.valve_lag_s:
            raise ValueError(f"limits.controller.tau_min_s ({ctl.tau_min_s} s) must be at least twice the valve "
                             f"lag plant.valve_lag_s ({self.plant.valve_lag_s} s)")
        if not ctl.gain_min_k_star <= 1.0 <= ctl.gain_max_k_star:
            raise ValueError(f"limits.controller: the gain range [{ctl.gain_min_k_star}, {ctl.gain_max_k_star}] k* "
                             "must contain k* itself")
        if self.limits.trajectory.check_dt_min_s > 1.0 / self.control.rate_hz:
            raise ValueError(f"limits.trajectory.check_dt_min_s ({self.limits.trajectory.check_dt_min_s} s) must not "
                             f"exceed the control period ({1.0 / self.control.rate_hz:g} s)")
        if self.limits.trajectory.check_public_concurrency > self.limits.trajectory.check_concurrency:
            raise ValueError("limits.trajectory.check_public_concurrency must not exceed check_concurrency")
        return self

    @property
    def gain_range(self) -> tuple[float, float]:
        """(smallest, largest) constant gain a run may ask, V/cm."""
        ctl = self.limits.controller
        return ctl.gain_min_k_star * self.control.k_star, ctl.gain_max_k_star * self.control.k_star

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
        # A secret is never echoed, not even when it is wrong.
        got = "<hidden>" if err["loc"] and err["loc"][-1] == "key" else repr(err.get("input"))
        parts.append(f"{loc}{what}: {err['msg']} (got {got})")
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
