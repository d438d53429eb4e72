"""The console server's one `Settings` object (STYLE.md point 8).

Everything `stewart-console serve` can be told lives here, validated on construction: an unsafe
or impossible value (a telemetry rate outside 20..100 Hz, a hardware URL that names no hardware
driver of the registry, faster-than-real-time simulation on the real platform) is refused with the
field named. The platform itself (Table 1, controller, safety defaults) is the control core's
`Config`, loaded from ``config_file``.
"""
from __future__ import annotations

import logging
import os
import secrets
from importlib import resources
from pathlib import Path
from typing import Literal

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


class Settings(BaseModel):
    """Settings of one console process. Units: s, Hz, bytes."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = Field("127.0.0.1", description="address the REST/websocket server binds (loopback by default)")
    port: int = Field(8000, ge=0, le=65535, description="REST/websocket TCP port; 0 picks a free one")
    viser_port: int = Field(8080, ge=0, le=65535, description="viser 3D view TCP port")
    viser_host: str = Field("127.0.0.1", description="address the viser 3D view binds: loopback unless set "
                                                     "here, whatever `host` is (the view has no authentication)")
    allowed_origins: tuple[str, ...] = Field((), description="browser origins (scheme://host[:port]) allowed besides "
                                                             "the console's own, e.g. its name on the network")
    config_file: Path | None = Field(None, description="platform TOML (default config/platform.toml)")
    plant: Literal["ideal", "realistic"] = Field("realistic", description="simulated plant fidelity")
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
                                                  "(server/loop_process.py): no GIL jitter from the server")
    rt_priority: int = Field(10, ge=0, le=99, description="SCHED_FIFO priority of the in-process loop thread "
                                                          "(1-99; 0: normal scheduling)")
    seed: int | None = Field(None, description="seed of the realistic plant (None: the config's)")
    max_body_bytes: int = Field(MAX_BODY_BYTES, gt=0, le=64 * 1024 * 1024,
                                description="largest accepted request body, bytes (larger: 413)")
    web_dir: Path = Field(DEFAULT_WEB_DIR, description="the dashboard's directory (index.html, static/)")

    @field_validator("hardware")
    @classmethod
    def _hardware_url(cls, v: str | None) -> str | None:
        if v is None:
            return v
        from control_core.drivers.registry import driver_mode

        if driver_mode(v) != "hardware":   # DriverUrlError (a ValueError) names the wrong part
            raise ValueError(f"hardware must be the URL of a hardware driver (udp://host:port or "
                             f"modbus-tcp://host:port?unit=N), got the simulator URL {v!r}; use plant instead")
        return v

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
                raise ValueError(f"allowed origin must be scheme://host[:port] (http or https), got {origin!r}")
        return tuple(o.rstrip("/") for o in v)

    @model_validator(mode="after")
    def _real_time_on_hardware(self) -> "Settings":
        if self.hardware is not None and self.sim_speed != 1.0:
            raise ValueError("sim_speed must be 1 with a hardware driver: the real platform runs in real time")
        return self

    @property
    def hardware_address(self) -> tuple[str, int] | None:
        """(host, port) of the I/O unit, or None on the simulator."""
        if self.hardware is None:
            return None
        from control_core.drivers.registry import parse_driver_url

        url = parse_driver_url(self.hardware)
        return url.target, url.port

    @property
    def driver_url(self) -> str:
        """The driver registry's URL of the console's driver: the hardware URL, else the
        simulator's (``sim:<plant>``, with ``?seed=`` on the realistic plant when one is set)."""
        if self.hardware is not None:
            return self.hardware
        from control_core.drivers.registry import simulator_url

        return simulator_url(self.plant, self.seed)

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


def resolve_token(settings: Settings) -> str:
    """The bearer token: STEWART_TOKEN, else the settings', else a new random one logged once."""
    env = os.environ.get(TOKEN_ENV)
    if env:
        return env
    if settings.token:
        return settings.token
    token = secrets.token_urlsafe(24)
    log.warning("no %s set: generated the console token for this run: %s", TOKEN_ENV, token)
    return token
