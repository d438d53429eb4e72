"""The API models of the console's state, its timing and the telemetry websocket (docs/API.md)."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import ConfigDict, Field

from .common import ConsoleState, Pose, Six, _Request, _Response, _six
from .motion import MotionStatus, StreamCounts

# --- state, halt, misc --------------------------------------------------------------------------

class StateResponse(_Response):
    mode: Literal["simulator", "hardware"] = Field(description="which driver the loop runs on (text)")
    state: ConsoleState = Field(description="console state (text)")
    halt_reason: str | None = Field(description="why the console is halted (text), null when not halted")
    pose: Pose | None = Field(description="pose estimated on-line (cm, deg)")
    run_id: str | None = Field(description="the current or last run (text)")
    stream: "StreamCounts | None" = Field(None, description="while streaming: the source followed and the counts")


class TimingResponse(_Response):
    """The control loop's schedule over its recent cycles (a window of about 60 s at 100 Hz)."""

    period_ms: float = Field(description="median measured control period, ms")
    jitter_ms_p50: float = Field(description="median lateness of a cycle's start after its deadline, ms")
    jitter_ms_p99: float = Field(description="99th percentile of that lateness, ms")
    jitter_ms_max: float = Field(description="largest lateness, ms")
    overruns: int = Field(description="cycles that started more than one period late since start (count)")
    gap_ms_max: float = Field(0.0, description="largest interval between two cycle starts, ms")
    stalls: int = Field(0, description="cycles that started more than safety.stall_s late since start "
                                       "(count; each halts an active run)")
    cycles: int = Field(description="cycles run since start (count)")
    latency_ms_p50: float | None = Field(None, description="the console's own stream latency, median over the "
                                                           "last 1000 streamed targets followed since start: "
                                                           "arrival (UDP listener, websocket) to the control "
                                                           "cycle whose valve command first uses it, ms (null "
                                                           "before the first)")
    latency_ms_p99: float | None = Field(None, description="99th percentile of that latency, ms")
    latency_ms_max: float | None = Field(None, description="largest of that latency, ms")
    latency_n: int = Field(0, description="streamed targets the latency figures are over (count)")



# --- telemetry ------------------------------------------------------------------------------------

class LoopTiming(_Response):
    period_ms: float | None = Field(description="measured control period, ms")
    jitter_ms_p99: float | None = Field(description="99th percentile of the deadline jitter, ms")
    overruns: int = Field(description="cycles that missed their deadline since start (count)")


class TelemetryFrame(_Response):
    """One websocket frame (docs/API.md, Websocket): the latest control cycle."""

    t: float | None = Field(description="trajectory time, s (negative during initial test and homing)")
    state: ConsoleState = Field(description="console state (text)")
    xi: Six = _six("piston displacements ξ_i", "cm")
    r: Six = _six("reference displacements r_i", "cm")
    u: Six = _six("valve voltages u_i", "V")
    k: Six = _six("gains k_i", "V/cm")
    f: Six = _six("static link forces f_P_ix (negative in compression)", "kgf")
    pose: Pose | None = Field(description="pose estimated on-line (cm, deg)")
    cond: float | None = Field(description="cond(D), dimensionless (null: singular)")
    warnings: list[str] = Field(description="warnings of this cycle (text)")
    loop: LoopTiming = Field(description="loop timing (ms, count)")
    run_id: str | None = Field(None, description="the current or last run (text)")
    halt_reason: str | None = Field(None, description="why the console is halted (text)")
    margins: list[Annotated[list[float | None], Field(min_length=2, max_length=2)]] | None = Field(
        None, description="load margins [push p_s·a1 + f, pull p_s·a2 − f] of links 1-6, kgf")
    pose_cmd: Pose | None = Field(None, description="commanded pose (cm, deg)")
    cond_halt: float | None = Field(None, description="the on-line halt threshold on cond(D) in force, dimensionless")
    cycle: int | None = Field(None, description="control cycle number since start (count): a gap between two "
                                                "frames is frames this client missed or the loop ran between them")
    motion: "MotionStatus | None" = Field(None, description="the active park / move / hold / stream motion; "
                                                           "null during runs and at rest")
    alarms: list[str] = Field(default_factory=list, description="ids of the standing alarms not shelved, newest "
                                                                "first (GET /api/alarms has them) (text)")
    alarms_rev: int = Field(0, description="goes up at every change of the alarms (raised, cleared, acknowledged, "
                                           "shelved): a client asks GET /api/alarms again when it changes (count)")
    control: str | None = Field(None, description="the user in control, or null: nobody (text)")


class WsHaltMessage(_Request):
    """Client → server on /ws/telemetry: latch the emergency halt (no token needed)."""

    model_config = ConfigDict(extra="ignore", strict=True)

    type: Literal["halt"] = Field(description="message type (text)")



TelemetryFrame.model_rebuild()
StateResponse.model_rebuild()
