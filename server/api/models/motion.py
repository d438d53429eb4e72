"""The API models of the operating modes: park, engage, move, hold, stream, and the stream's
websocket messages (docs/API.md)."""
from __future__ import annotations

from pydantic import ConfigDict, Field, create_model

from .common import ConsoleState, Controller, Pose, _Request, _Response, _pose_fields

class _TargetPoseBase(_Request):
    model_config = ConfigDict(extra="forbid", strict=False, allow_inf_nan=False)


TargetPose = create_model(
    "TargetPose", __base__=_TargetPoseBase, __module__=__name__,
    __doc__="A target pose: every field required and finite (cm, deg; docs/SPEC.md section 3).",
    **_pose_fields(float, {"cm": {"ge": -500, "le": 500}, "deg": {"ge": -180, "le": 180}}))


class ModeRequest(_Request):
    """The optional body of park and engage."""

    feedforward: bool = Field(True, description="feed the reference's link speeds forward (docs/SPEC.md section 21): "
                                                "u = k·(e + τ·ṙ); false: the paper's u = k·e")


class MoveRequest(_Request):
    pose: TargetPose = Field(description="the target pose (cm, deg)")
    feedforward: bool = Field(True, description="feed the reference's link speeds forward (docs/SPEC.md section 21): "
                                                "u = k·(e + τ·ṙ); false: the paper's u = k·e")
    speed_scale: float = Field(1.0, gt=0.0, le=1.0, description="fraction of the configured velocity limits; "
                                                                 "acceleration and jerk scale with its square and "
                                                                 "cube, dimensionless, 0 < s <= 1")


class StreamStartRequest(_Request):
    feedforward: bool = Field(True, description="feed the reference's link speeds forward (docs/SPEC.md section 21): "
                                                "u = k·(e + τ·ṙ); false: the paper's u = k·e")
    controller: Controller = Field("computed_force",
                                   description="constant gain (45) or computed-force gain (46) (text)")
    gain: float | None = Field(None, gt=0.0, description="constant gain, V/cm (default k*); the limits of a "
                                                          "run (GET /api/config limits.controller)")
    tau: float | None = Field(None, gt=0.0, description="τ of the computed-force gain, s (default from (49) at the "
                                                        "pose held, never an earlier mode's); the limits of a run")
    source: str | None = Field(None, max_length=64,
                               description="udp:HOST:PORT (HOST an IPv4 address): only datagrams from that "
                                           "sender are followed (the listener drops every other one, counted); "
                                           "\"ws\": only the first WS /ws/stream session that sends after the "
                                           "start is followed (other sessions and UDP dropped, counted); "
                                           "default: the first sender after the start is bound (text)")


class StreamAcceptRequest(_Request):
    source: str | None = Field(None, max_length=64,
                               description="udp:HOST:PORT to follow from now on instead of the bound source "
                                           "(a sender restarted on another port); null (or \"ws\" for a ws "
                                           "stream): the first sender (session) from now on is bound (text)")


class StreamAcceptAnswer(_Response):
    state: ConsoleState = Field(description="console state after the command (text)")
    source: str | None = Field(description="the source now followed, null until the next sender (text)")
    previous: str | None = Field(description="the source given up, null when none was bound (text)")


class StreamCounts(_Response):
    source: str | None = Field(description="the stream's source: udp:HOST:PORT or ws:HOST:PORT (text)")
    named: bool = Field(False, description="true: the source was named by stream/start or an accept; false: the "
                                           "first sender after the start was bound (or none yet)")
    received: int = Field(description="targets received (count)")
    limited: int = Field(description="targets outside the on-line envelope, not followed (count)")
    dropped: int = Field(description="targets refused before the loop: garbled, a second source (count)")
    rate_hz: float = Field(description="rate of received targets, Hz")
    held: bool = Field(description="no target for stream_timeout_ms: holding in place")
    session_user: str | None = Field(None, description="a \"ws\" stream: the user of the websocket session "
                                                       "followed, null until one sends (text)")
    dropped_by: dict[str, int] | None = Field(None, description="a \"ws\" stream: targets dropped before the "
                                                               "loop per reason: other_session, udp (count)")
    latency_ms_p50: float | None = Field(None, description="the console's own stream latency, median over this "
                                                           "stream's last 500 targets followed: a target's arrival "
                                                           "(UDP listener, websocket) to the control cycle whose "
                                                           "valve command first uses it, ms (null before one)")
    latency_ms_p99: float | None = Field(None, description="99th percentile of that latency, ms")
    latency_n: int = Field(0, description="targets the latency percentiles are over (count)")


class MotionStatus(_Response):
    kind: str = Field(description="park, move, hold or stream (text)")
    label: str = Field(description="what the motion does, in words (text)")
    target: Pose | None = Field(description="the motion's target pose (cm, deg)")
    seconds_left: float = Field(description="time to reach the target at the motion limits, s")
    controller: str = Field(description="constant or computed_force (text)")
    gain: float | None = Field(None, description="the constant gain in force, V/cm (constant controller)")
    tau: float | None = Field(None, description="τ of the computed-force gain in force, s (computed_force)")
    feedforward: bool | None = Field(None, description="the reference's link speeds fed forward "
                                                       "(docs/SPEC.md section 21); null for a mode of one's own")
    stream: StreamCounts | None = Field(None, description="stream counters while streaming")
    session: str | None = Field(None, description="the id of the mode's session (GET /api/sessions/{id}), null "
                                                  "outside one (text)")


class MotionAnswer(_Response):
    state: ConsoleState = Field(description="console state after the request (text)")


class WsStreamAuth(_Request):
    """Client → server, first message on /ws/stream: the operator token."""

    token: str = Field(min_length=1, max_length=512, description="the bearer token (text)")


class WsStreamTarget(_Request):
    """Client → server on /ws/stream after the token: one target pose."""

    pose: TargetPose = Field(description="the target pose (cm, deg)")
