"""The API models of the payload, the configuration, the vocabulary, health, halt and the 3D view
(docs/API.md)."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import ConfigDict, Field

from control_core.config import (ActuatorConfig, Config, ControlConfig, GeometryConfig, LimitsConfig, LinksConfig,
                                 LogsConfig, MotionConfig, PlantConfig, SafetyConfig, SensorsConfig, StreamConfig,
                                 WeightsConfig)

from .common import ConsoleState, Controller, RunStatus, _Request, _Response



class PayloadMass(_Request):
    """One point mass on the platform, within the envelope of GET /api/config limits.payload."""

    weight_kgf: float = Field(gt=0, description="weight of the mass, kgf (> 0)")
    position_cm: Annotated[list[float], Field(min_length=3, max_length=3)] = Field(
        description="position [x, y, z] of the mass in the platform frame {P}, cm")


class PayloadDocument(_Request):
    """Point masses on the platform; an empty list is the bare platform (its own weight is in the config).
    The total is at most the rated load (GET /api/config limits.payload.rated_load_kgf); PUT /api/payload
    also refuses a payload that leaves a link without push or pull margin at the current pose."""

    masses: list[PayloadMass] = Field(description="the point masses (weights in kgf, positions in cm in {P})")


class PayloadResponse(_Response):
    """The payload in force, with its totals."""

    masses: list[PayloadMass] = Field(description="the point masses (weights in kgf, positions in cm in {P})")
    total_weight_kgf: float = Field(ge=0, description="sum of the masses' weights, kgf (platform excluded)")



class HaltResponse(_Response):
    state: ConsoleState = Field(description="console state after the request (text)")


class ResetResponse(_Response):
    """POST /api/halt/reset: the state after the reset, and what a client needs to tell a halt
    that came back at once from frames that were on their way before the reset."""

    state: ConsoleState = Field(description="console state after the reset (text)")
    halt_reason: str | None = Field(None, description="the fault that halted the console again at once, "
                                    "null when it did not (text)")
    cycle: int | None = Field(None, description="the loop's cycle count when the halt was cleared: a telemetry "
                              "frame of a later cycle follows the reset, one of this cycle or an earlier one may "
                              "predate it. Null after a reset that started a new loop process (its cycles count "
                              "afresh) (dimensionless)")


class HaltPortStatus(_Response):
    """The halt port's listener process (server/halt/port.py)."""

    url: str = Field(description="where it answers POST /api/halt, http://host:port/api/halt (text)")
    state: Literal["starting", "listening", "restarting", "stopped"] = Field(
        description="listening, or restarting after its listener died or stopped answering (text)")
    pid: int | None = Field(description="process id of the listener, null while none runs (dimensionless)")
    realtime: bool = Field(description="whether the listener runs at real-time priority (SCHED_FIFO)")
    restarts: int = Field(description="listeners started again after a failure since the console started (count)")
    last_failure: str | None = Field(description="why the last listener was replaced, null if none was (text)")
    halts: int = Field(description="halts taken on the halt port since the console started (count)")


class HealthResponse(_Response):
    status: Literal["ok"] = Field(description="always ok while the server answers (text)")
    halt_port: HaltPortStatus | None = Field(None, description="the halt port, null when it is off")


class ViewerResponse(_Response):
    url: str | None = Field(description="URL of the viser 3D view (text), null when it is disabled")


class ConsoleSettings(_Response):
    mode: Literal["simulator", "hardware"] = Field(description="which driver the loop runs on (text)")
    plant: str | None = Field(description="simulated plant fidelity, ideal, realistic or calibrated (text); null on hardware")
    telemetry_hz: float = Field(description="websocket telemetry frame rate, Hz")
    sim_speed: float = Field(description="simulated cycles per real-time cycle, dimensionless (1: real time)")
    max_body_bytes: int = Field(description="largest accepted request body, bytes")
    control_idle_s: float | None = Field(None, description="control is released after this long without a "
                                                           "command from its holder, at rest, s")
    alarm_max_shelve_min: float | None = Field(None, description="longest an alarm may be shelved, minutes "
                                                                 "(of 60 s)")
    arm_timeout_s: float | None = Field(None, description="on live hardware, an arm expires after this long, s")
    halt_port: int | None = Field(None, description="TCP port of the halt port on the console's host (POST "
                                                     "/api/halt there, no token), null when it is off (dimensionless)")


class Vocabulary(_Response):
    """The names the API uses, each list defined once in the control core: a client derives its
    own lists from these instead of spelling them out."""

    states: list[ConsoleState] = Field(description="every console state (text)")
    run_states: list[ConsoleState] = Field(description="the states of a run, in order (text)")
    motion_states: list[ConsoleState] = Field(description="the operating modes outside runs in which the valves "
                                                           "are driven (text)")
    active_states: list[ConsoleState] = Field(description="states in which the loop drives the valves: a run or "
                                                           "a motion (text)")
    start_states: list[ConsoleState] = Field(description="states from which a run, park, engage or move may "
                                                          "start (text)")
    stream_start_states: list[ConsoleState] = Field(description="states from which a stream may start (text)")
    tracking_states: list[ConsoleState] = Field(description="states in which the loop follows a reference, so "
                                                             "that tracking errors mean something (text)")
    run_statuses: list[RunStatus] = Field(description="every status of a run in the history (text)")
    controllers: list[Controller] = Field(description="the controllers a run or a stream may use (text)")
    pose_fields: list[str] = Field(description="the fields of a pose, in order: x, y, z in cm, then the Z-Y-X "
                                               "angles in deg (text)")
    pose_units: dict[str, str] = Field(description="the unit of each pose field (text): cm or deg")


class ConfigResponse(Config):
    """The configuration in force (Table 1, controller, safety, plant) and where to find the 3D view."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    geometry: GeometryConfig = Field(description="platform geometry, Table 1 (cm, rad)")
    weights: WeightsConfig = Field(description="platform and link weights, Table 1 (kgf)")
    links: LinksConfig = Field(description="link length range (cm)")
    actuator: ActuatorConfig = Field(description="cylinders and valves, Table 1 (cm², kgf/cm², V)")
    sensors: SensorsConfig = Field(description="LVDT and gyro scales (V/cm, V, deg/s)")
    control: ControlConfig = Field(description="control loop (Hz, V/cm, s, cm/s)")
    safety: SafetyConfig = Field(description="safety defaults at start (dimensionless, 1/s)")
    plant: PlantConfig = Field(description="realistic simulator's assumed parameters (kgf, s, V, deg/s)")
    motion: MotionConfig = Field(description="park and neutral poses, generator limits, on-line envelope "
                                             "(cm, deg, cm/s, deg/s, kgf, ms, s)")
    stream: StreamConfig = Field(description="text format of streamed pose targets (text, cm, deg)")
    logs: LogsConfig = Field(description="the bound of a session's per-cycle log (MB)")
    limits: LimitsConfig = Field(description="what a request may ask: payload (kgf, cm), controller (k*, s), "
                                             "thresholds (dimensionless, 1/s), trajectories (count, s)")
    viewer_url: str | None = Field(description="URL of the viser 3D view (text), null when it is disabled")
    vocabulary: Vocabulary = Field(description="the names of states, run statuses, controllers and pose fields "
                                               "(text)")
    halt_url: str | None = Field(None, description="URL of the halt port's POST /api/halt (text), null when it is off")
    calibration: str | None = Field(None, description="the calibration in force (GET /api/calibrations/{id}), "
                                                      "null: the nominal Table 1 model (text)")
    console: ConsoleSettings = Field(description="the server's own settings (Hz, bytes)")
