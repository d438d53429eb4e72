"""The configuration of the I/O links: ``[hardware.udp]`` (the console's own protocol) and
``[hardware.modbus]`` (a Modbus TCP unit's register map and scaling), docs/PROTOCOL.md."""
from __future__ import annotations

from pydantic import Field, SecretStr, field_validator, model_validator

from .config_base import Frozen as _Frozen

__all__ = ["UdpLinkConfig", "ModbusConfig", "HardwareConfig", "MODBUS_V_PER_COUNT", "MODBUS_MAX_READ",
           "MODBUS_MAX_WRITE"]


class UdpLinkConfig(_Frozen):
    """The I/O link over UDP (docs/PROTOCOL.md). The shared key is looked up, in order, in the
    environment variable STEWART_IO_KEY, in ``key``, in the file ``key_file``; it is never logged
    and never part of a dump of the configuration."""

    key: SecretStr | None = Field(
        None, exclude=True, repr=False,
        description="shared key of the I/O link (text, at least 16 bytes; better in STEWART_IO_KEY "
                    "or key_file than here); empty: not set")
    key_file: str | None = Field(
        None, description="file holding the shared key (text; readable by its owner only, mode 0600); "
                          "empty: ~/.config/stewart-console/io.key")
    max_unacked_commands: int = Field(
        3, ge=1, le=100, description="commands the I/O unit may leave unacknowledged before it is a "
                                     "fault, count (3 = 30 ms at 100 Hz, below the unit's 50 ms watchdog)")
    connect_timeout_s: float = Field(
        1.0, gt=0, le=30, description="longest wait for the first sensor frame of a session, s")

    @field_validator("key", mode="before")
    @classmethod
    def _key_length(cls, v):
        if isinstance(v, SecretStr):
            v = v.get_secret_value()
        if v is None or v == "":
            return None
        if not isinstance(v, str):
            raise ValueError("must be text")
        if len(v.encode()) < 16:
            raise ValueError(f"must be at least 16 bytes (has {len(v.encode())})")
        return SecretStr(v)

    @field_validator("key_file", mode="before")
    @classmethod
    def _empty_path(cls, v):
        return None if v == "" else v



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
    udp: UdpLinkConfig = Field(UdpLinkConfig(), description="the I/O unit over UDP (udp://HOST:PORT)")
    modbus: ModbusConfig = Field(ModbusConfig(), description="Modbus TCP I/O unit: register map (addresses), "
                                                              "scaling (V per count, V), timeout and watchdog (ms)")
