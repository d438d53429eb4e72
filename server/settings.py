"""The console server's one `Settings` object (STYLE.md point 8).

Everything `stewart-console serve` can be told lives here, validated on construction: an unsafe
or impossible value (a telemetry rate outside 20..100 Hz, a hardware URL that names no hardware
driver of the registry, faster-than-real-time simulation on the real platform) is refused with the
field named. The platform itself (Table 1, controller, safety defaults) is the control core's
`Config`, loaded from ``config_file``.
"""
from __future__ import annotations

import logging
import ipaddress
import os
import re
import secrets
from importlib import resources
from pathlib import Path
from typing import Literal
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parent.parent


def _default_web_dir() -> Path:
    """``web/`` of the repository checkout, else the copy shipped in the wheel (server/_web)."""
    checkout = REPO_ROOT / "web"
    if (checkout / "index.html").is_file():
        return checkout
    return Path(str(resources.files("server") / "_web"))


DEFAULT_WEB_DIR = _default_web_dir()
TOKEN_ENV = "STEWART_TOKEN"
MAX_BODY_BYTES = 5 * 1024 * 1024
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
_HOST_NAME = re.compile(r"(\*\.)?[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?|[0-9A-Fa-f:.]{2,45}")


class Settings(BaseModel):
    """Settings of one console process. Units: s, Hz, bytes."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = Field("127.0.0.1", description="address the REST/websocket server binds (loopback by default)")
    port: int = Field(8000, ge=0, le=65535, description="REST/websocket TCP port; 0 picks a free one")
    viser_port: int = Field(8080, ge=0, le=65535, description="viser 3D view TCP port")
    config_file: Path | None = Field(None, description="platform TOML (default config/platform.toml)")
    plant: Literal["ideal", "realistic", "calibrated"] = Field(
        "realistic", description="simulated plant fidelity (calibrated: the realistic plant with the model of "
                                 "calibration_file)")
    hardware: str | None = Field(None, description="URL of the platform's I/O unit (udp://host:port or "
                                                   "modbus-tcp://host:port?unit=N); None: simulator")
    data_dir: Path = Field(Path("data"), description="directory of the SQLite database and the run logs")
    telemetry_hz: float = Field(30.0, ge=20.0, le=100.0, description="websocket telemetry frame rate, Hz")
    stream_udp_port: int | None = Field(None, ge=0, le=65535,
                                        description="UDP port of the pose stream on the console's host (None: off; 0: a free one)")
    viewer: bool = Field(True, description="start the viser 3D view")
    token: str | None = Field(None, min_length=16,
                              description="bearer token; the environment's STEWART_TOKEN wins over it")
    sim_speed: float = Field(1.0, ge=1.0, le=1000.0,
                             description="simulator only: control cycles run this many times faster than "
                                         "real time (tests); 1 = real time on absolute deadlines")
    loop_process: bool = Field(True, description="run the control loop in a process of its own "
                                                  "(server/loop_host/): no GIL jitter from the server")
    rt_priority: int = Field(10, ge=0, le=99, description="SCHED_FIFO priority of the in-process loop thread "
                                                          "(1-99; 0: normal scheduling)")
    seed: int | None = Field(None, description="seed of the realistic plant (None: the config's)")
    calibration_file: Path | None = Field(None, description=(
        "a calibration document file imported and put in force at start (docs/API.md \"Calibrations\"); "
        "with plant calibrated also the simulated plant's model"))
    halt_port: int | None = Field(None, ge=0, le=65535, description=(
        "TCP port of the halt port, a listener process of its own answering POST /api/halt on the console's "
        "host (server/halt/port.py); None: off, 0: a free one. `serve` sets it to the console's port + 1"))
    max_body_bytes: int = Field(MAX_BODY_BYTES, gt=0, le=64 * 1024 * 1024,
                                description="largest accepted request body, bytes (larger: 413)")
    web_dir: Path = Field(DEFAULT_WEB_DIR, description="the dashboard's directory (index.html, static/)")
    viser_host: str = Field("127.0.0.1", description="address the viser 3D view binds (it has no authentication: "
                                                     "loopback unless set on purpose)")
    allowed_hosts: tuple[str, ...] = Field((), max_length=64, description=(
        "names the console answers to besides 127.0.0.1, localhost, ::1 and the bound host (Host header "
        "check against DNS rebinding); a name, an IP address or *.domain"))
    allowed_origins: tuple[str, ...] = Field((), max_length=64, description=(
        "web origins (scheme://host[:port]) allowed besides the console's own to send commands and open "
        "websockets (CORS)"))
    max_ws_clients: int = Field(64, ge=1, le=1024, description="websocket clients served at once; more are refused")
    max_connections: int = Field(256, ge=16, le=4096,
                                 description="concurrent connections and requests uvicorn serves (beyond: 503)")
    head_timeout_s: float = Field(5.0, ge=0.5, le=120.0, description=(
        "a connection of the main port whose request head is not complete within this time (of its "
        "connection, or of its first byte after a response) is closed, s"))
    max_connections_per_client: int = Field(32, ge=2, le=4096, description=(
        "connections one client address holds on the main port; a new one beyond them closes that "
        "client's oldest idle connection (or is closed itself when every one has a request in progress)"))
    ws_send_timeout_s: float = Field(2.0, ge=0.1, le=30.0,
                                     description="a websocket client that takes longer than this to take a "
                                                 "frame is dropped, s")
    ws_ping_interval_s: float = Field(1.0, ge=0.2, le=60.0,
                                      description="websocket ping period (a client that does not answer is dropped), s")
    ws_ping_timeout_s: float = Field(4.0, ge=0.5, le=60.0, description="time allowed for a websocket pong, s")
    access_log: bool = Field(False, description=(
        "log every HTTP request and websocket connection at INFO (uvicorn's access lines); off by default: "
        "the event journal records every state-changing request, and a line per request is a log flood "
        "anyone who reaches the port can cause"))
    control_idle_s: float = Field(600.0, ge=1.0, le=86_400.0, description=(
        "control is released after this long without a command from its holder while the platform is at "
        "rest (idle, done, parked, halted), s"))
    arm_timeout_s: float = Field(30.0, ge=1.0, le=600.0, description=(
        "on live hardware, an arm (POST /api/control/arm) is good for one motion command within this long, s"))
    alarm_max_shelve_min: float = Field(480.0, ge=1.0, le=7 * 24 * 60.0,
                                        description="longest an alarm may be shelved, min")
    journal_max_events: int = Field(100_000, ge=1000, le=10_000_000,
                                    description="events kept in the journal (older ones are pruned)")

    @field_validator("hardware")
    @classmethod
    def _hardware_url(cls, v: str | None) -> str | None:
        if v is None:
            return v
        from control_core.hardware.registry import driver_mode

        if driver_mode(v) != "hardware":   # DriverUrlError (a ValueError) names the wrong part
            raise ValueError(f"hardware must be the URL of a hardware driver (udp://host:port or "
                             f"modbus-tcp://host:port?unit=N), got the simulator URL {v!r}; use plant instead")
        return v

    @field_validator("allowed_hosts")
    @classmethod
    def _host_names(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for name in v:
            if not _HOST_NAME.fullmatch(name):
                raise ValueError(f"allowed host {name!r} is not a host name, an IP address or *.domain")
        return tuple(name.lower() for name in v)

    @field_validator("allowed_origins")
    @classmethod
    def _origins(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for origin in v:
            parts = urlsplit(origin)
            try:
                parts.port
            except ValueError:
                ok = False
            else:
                ok = (parts.scheme in ("http", "https") and bool(parts.hostname)
                      and parts.path in ("", "/") and not parts.query and not parts.fragment)
            if not ok:
                raise ValueError(f"allowed origin {origin!r} must be scheme://host[:port] (http or https)")
        return tuple(o.lower().rstrip("/") for o in v)

    @model_validator(mode="after")
    def _real_time_on_hardware(self) -> "Settings":
        if self.hardware is not None and self.sim_speed != 1.0:
            raise ValueError("sim_speed must be 1 with a hardware driver: the real platform runs in real time")
        return self

    @model_validator(mode="after")
    def _calibrated_plant_has_a_file(self) -> "Settings":
        if self.hardware is None and self.plant == "calibrated" and self.calibration_file is None:
            raise ValueError("plant calibrated needs calibration_file (--calibration FILE): the model it simulates")
        return self

    @property
    def hardware_address(self) -> tuple[str, int] | None:
        """(host, port) of the I/O unit, or None on the simulator."""
        if self.hardware is None:
            return None
        from control_core.hardware.registry import parse_driver_url

        url = parse_driver_url(self.hardware)
        return url.target, url.port

    @property
    def driver_url(self) -> str:
        """The driver registry's URL of the console's driver: the hardware URL, else the
        simulator's (``sim:<plant>``, with ``?seed=`` on the realistic plant when one is set)."""
        if self.hardware is not None:
            return self.hardware
        from control_core.hardware.registry import simulator_url

        return simulator_url(self.plant, self.seed, self.calibration_file)

    @property
    def console_origins(self) -> tuple[str, ...]:
        """The browser origins of the console's own pages (its loopback names and bind address on
        its port) and the allowed ones."""
        names = {"127.0.0.1", "localhost", "[::1]"}
        if self.host not in ("0.0.0.0", "::", ""):
            names.add(f"[{self.host}]" if ":" in self.host else self.host)
        return tuple(sorted(f"http://{n}:{self.port}" for n in names)) + self.allowed_origins

    @property
    def database_path(self) -> Path:
        return self.data_dir / "console.sqlite3"

    @property
    def logs_dir(self) -> Path:
        return self.data_dir / "logs"


def is_loopback(host: str) -> bool:
    """True for an address that only this machine can reach (127.0.0.0/8, ::1, localhost)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def explicit_token(settings: Settings) -> str | None:
    """The token the operator set (STEWART_TOKEN or the settings'), None when one would be generated."""
    return os.environ.get(TOKEN_ENV) or settings.token


def resolve_token(settings: Settings) -> str:
    """The bearer token: STEWART_TOKEN, else the settings', else a new random one (never logged:
    `stewart-console serve` shows it once, see server/commands/serve.py)."""
    env = os.environ.get(TOKEN_ENV)
    if env:
        return env
    if settings.token:
        return settings.token
    return secrets.token_urlsafe(24)
